#!/usr/bin/env bash
# Pass-through chains, Kestrel against GStreamer, in one run on this machine:
#   source -> K pass-through nodes -> sink, K = 1 and 10, a shared 640x480x3 frame,
#   Kestrel sequential, pipelined and pool (its default workers, and one worker); GStreamer
#   `fakesrc ! identity xK ! fakesink` and the threaded `fakesrc ! (queue ! identity) xK ! fakesink`.
# Prints ns per hop for each and the ratios against the targets. GStreamer's queue holds 200
# buffers by default; the Kestrel pipelined chain runs with 64 and with its default 16. Builds nothing: it uses the
# build tree given as $1 (default: build). Installs gstreamer1.0-tools if it is missing.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
bench="$build/bin/chain_bench"
[[ -x "$bench" ]] || { echo "no $bench: build first (make build)" >&2; exit 1; }
command -v gst-launch-1.0 >/dev/null || bash "$root/.ci/install-deps" --bench

now() { date +%s%N; }
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }

# ns per hop of a GStreamer launch line with N buffers, start-up cost removed by taking the
# difference of two runs (N and N/5 buffers); median of 3.
gst_throughput() {  # k threaded
  local k=$1 threaded=$2 n=$3 chain="" i
  for ((i = 0; i < k; i++)); do chain+="$([[ $threaded == 1 ]] && echo 'queue ! ')identity ! "; done
  local small=$((n / 5)) runs=()
  for _ in 1 2 3; do
    local t0 t1 t2
    t0=$(now); gst-launch-1.0 -q fakesrc sizetype=empty num-buffers=$small ! $chain fakesink >/dev/null
    t1=$(now); gst-launch-1.0 -q fakesrc sizetype=empty num-buffers=$n ! $chain fakesink >/dev/null
    t2=$(now)
    runs+=("$(( ((t2 - t1) - (t1 - t0)) / ((n - small) * (k + 1)) ))")
  done
  printf '%s\n' "${runs[@]}" | median
}

# p50 and p99 ns per queue hop, one buffer in flight at 1 kHz (GStreamer's latency tracer).
gst_latency() {  # k
  local k=$1 chain="" i
  for ((i = 0; i < k; i++)); do chain+="queue ! identity ! "; done
  GST_TRACERS="latency" GST_DEBUG="GST_TRACER:7" GST_DEBUG_NO_COLOR=1 gst-launch-1.0 -q \
    fakesrc sizetype=fixed sizemax=1 filltype=zero datarate=1000 sync=true is-live=true \
    format=time num-buffers=2000 ! $chain fakesink 2>&1 |
    sed -nE 's/.*latency, src.*time=\(guint64\)([0-9]+).*/\1/p' | tail -n +200 | sort -n |
    awk -v k="$k" '{a[NR]=$1} END {printf "%d %d\n", a[int(NR*0.5)]/k, a[int(NR*0.99)]/k}'
}

# chain_bench's figures are on the one line that names them; its log may print beside it.
ours() {  # executor k frames [queue [more chain_bench options]] -> ns per hop, median of 3
  local exe=$1 k=$2 n=$3 queue=${4:-16} runs=()
  shift $(($# < 4 ? $# : 4))
  for _ in 1 2 3; do
    runs+=("$("$bench" --executor "$exe" --k "$k" --frames "$n" --queue "$queue" "$@" |
      sed -nE 's/.*ns_per_hop=([0-9.]+).*/\1/p')")
  done
  printf '%s\n' "${runs[@]}" | median
}

echo "machine: $(nproc) cores, $(uname -m); $(gst-launch-1.0 --version | head -1)"
printf '\n%-34s %12s %12s\n' "throughput, ns per hop" "K=1" "K=10"
declare -A t
for k in 1 10; do
  t[seq,$k]=$(ours sequential $k 300000)
  t[pipe,$k]=$(ours pipelined $k 100000 64)
  t[pipe16,$k]=$(ours pipelined $k 100000 16)
  t[pool,$k]=$(ours pool $k 100000 16)
  t[pool1,$k]=$(ours pool $k 100000 16 --threads 1)
  t[gid,$k]=$(gst_throughput $k 0 200000)
  t[gq,$k]=$(gst_throughput $k 1 50000)
done
printf '%-34s %12s %12s\n' "kestrel sequential" "${t[seq,1]}" "${t[seq,10]}"
printf '%-34s %12s %12s\n' "gstreamer identity chain" "${t[gid,1]}" "${t[gid,10]}"
printf '%-34s %12s %12s\n' "kestrel pipelined, queue 64" "${t[pipe,1]}" "${t[pipe,10]}"
printf '%-34s %12s %12s\n' "kestrel pipelined, queue 16" "${t[pipe16,1]}" "${t[pipe16,10]}"
printf '%-34s %12s %12s\n' "kestrel pool, queue 16" "${t[pool,1]}" "${t[pool,10]}"
printf '%-34s %12s %12s\n' "kestrel pool, 1 thread, queue 16" "${t[pool1,1]}" "${t[pool1,10]}"
printf '%-34s %12s %12s\n' "gstreamer queue chain (200 deep)" "${t[gq,1]}" "${t[gq,10]}"

printf '\n%-34s %12s %12s\n' "latency at 1 kHz, ns per hop" "p50" "p99"
for k in 1 10; do
  read -r lp50 lp99 < <("$bench" --executor pipelined --k $k --frames 3000 --latency |
    sed -nE 's/.*p50_ns_per_hop=([0-9]+) p99_ns_per_hop=([0-9]+).*/\1 \2/p')
  read -r pp50 pp99 < <("$bench" --executor pool --k $k --frames 3000 --latency |
    sed -nE 's/.*p50_ns_per_hop=([0-9]+) p99_ns_per_hop=([0-9]+).*/\1 \2/p')
  read -r gp50 gp99 < <(gst_latency $k)
  # The same chain with every thread on one core: a handoff then never wakes an idle core.
  read -r cp50 cp99 < <(taskset -c 0 "$bench" --executor pipelined --k $k --frames 3000 --latency |
    sed -nE 's/.*p50_ns_per_hop=([0-9]+) p99_ns_per_hop=([0-9]+).*/\1 \2/p')
  printf '%-34s %12s %12s\n' "kestrel pipelined K=$k" "$lp50" "$lp99" \
    "kestrel pipelined K=$k, one core" "$cp50" "$cp99" "kestrel pool K=$k" "$pp50" "$pp99" \
    "gstreamer queue K=$k" "$gp50" "$gp99"
  t[lp50,$k]=$lp50; t[lp99,$k]=$lp99; t[gp50,$k]=$gp50; t[cp50,$k]=$cp50; t[cp99,$k]=$cp99
  t[pp50,$k]=$pp50; t[pp99,$k]=$pp99
done

ratio() { awk -v a="$1" -v b="$2" 'BEGIN {printf "%.2f", a / b}'; }
echo
echo "targets (K=1 / K=10):"
echo "  sequential ns per hop <= 60 (issue bar 100):      ${t[seq,1]} / ${t[seq,10]}"
echo "  pipelined throughput vs gst queue, >= 3x:         $(ratio "${t[gq,1]}" "${t[pipe,1]}")x / $(ratio "${t[gq,10]}" "${t[pipe,10]}")x (queue 64)"
echo "                                                    $(ratio "${t[gq,1]}" "${t[pipe16,1]}")x / $(ratio "${t[gq,10]}" "${t[pipe16,10]}")x (queue 16, the default)"
echo "  pipelined p50 latency / gst queue p50, <= 0.5:    $(ratio "${t[lp50,1]}" "${t[gp50,1]}") / $(ratio "${t[lp50,10]}" "${t[gp50,10]}")"
echo "  pipelined p99 / p50, <= 5:                        $(ratio "${t[lp99,1]}" "${t[lp50,1]}") / $(ratio "${t[lp99,10]}" "${t[lp50,10]}")"
echo "                                                    $(ratio "${t[cp99,1]}" "${t[cp50,1]}") / $(ratio "${t[cp99,10]}" "${t[cp50,10]}") (one core: taskset -c 0)"
echo "  sequential vs gst identity chain:                 $(ratio "${t[seq,1]}" "${t[gid,1]}")x / $(ratio "${t[seq,10]}" "${t[gid,10]}")x"
echo "pool, beside them (no target):"
echo "  pool throughput vs gst queue:                     $(ratio "${t[gq,1]}" "${t[pool,1]}")x / $(ratio "${t[gq,10]}" "${t[pool,10]}")x"
echo "  pool ns per hop / sequential's:                   $(ratio "${t[pool,1]}" "${t[seq,1]}") / $(ratio "${t[pool,10]}" "${t[seq,10]}"); 1 thread: $(ratio "${t[pool1,1]}" "${t[seq,1]}") / $(ratio "${t[pool1,10]}" "${t[seq,10]}")"
echo "  pool p50 latency / gst queue p50:                 $(ratio "${t[pp50,1]}" "${t[gp50,1]}") / $(ratio "${t[pp50,10]}" "${t[gp50,10]}")"
echo "  pool p99 / p50:                                   $(ratio "${t[pp99,1]}" "${t[pp50,1]}") / $(ratio "${t[pp99,10]}" "${t[pp50,10]}")"
