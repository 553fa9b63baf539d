#!/usr/bin/env bash
# Images over DDS on loopback, Kestrel against Cyclone DDS's own ddsperf in one run on this
# machine, two processes each, the same network configuration (graphs/dds/loopback.xml through
# CYCLONEDDS_URI) and the same sample size:
#   throughput: a still test_pattern frame as fast as it goes through dds_publish (reliable,
#     keep-all, queue samples) to dds_subscribe (sequential) for 8 s (secs), against
#     `ddsperf pub size S` / `ddsperf sub` (reliable, keep-all; ddsperf batches its writes)
#     for as long; samples per second and CPU (both processes, start-up included) per sample.
#     Both rates are counted alike, as ddsperf counts its own: the samples the subscriber took
#     in each second, the median of the seconds from the third on (Kestrel's from its run
#     report's one-second series, counted from the second its first sample came in), so that
#     neither start-up nor discovery is in either; Kestrel's whole-run mean is printed too.
#     The publisher's graph runs sequential (one thread: its writes come faster than one in
#     0.5 ms, so the default linger_us holds them for the next) and pipelined (a thread per
#     node: the publisher falls behind its source, so its queue fills and it batches), each
#     with queue 8 and 32 (each printed, with the share of samples held for a queued one,
#     batched, and for the linger). A rate moves by a fifth from one minute to the next on
#     this VM, so the best of the four then runs against ddsperf in THROUGHPUT_ROUNDS rounds
#     (default 3), one run of each a round, who goes first alternating; the figure is the
#     median of the rounds' ratios (and of their rates and CPU). The rounds run twice: with
#     the processes where the scheduler puts them, then with each process pinned to a core of
#     its own (Kestrel's by executor.cpus in its graphs, ddsperf's by taskset from its start;
#     Kestrel's publisher then sequential, with the queue picked unpinned);
#   latency: the frame at 100 Hz, capture -> the subscriber's node end (the still frame costs
#     its source nothing, so this is publish -> subscriber's node end), against ddsperf's own
#     one-way latency: `ddsperf pub 100Hz size S` to `ddsperf -l sub`, which takes each sample
#     in a listener and times it from the write's source timestamp (the clocks are one here).
#     Also printed: `ddsperf ping 100Hz size S` / `pong`, whose figures are already half the
#     round trip (ddsperf divides by 2 before it prints), for reference.
#     Latency on this VM moves by half from one minute to the next, so ROUNDS rounds (default
#     5) alternate Kestrel and ddsperf, and the ratio is the median of the rounds' ratios.
#     Each round also runs, for what the target's ratio is made of (not part of the target):
#     `ddsperf -l sub waitset`, which takes each sample on a thread of its own woken by a
#     waitset, as a framework that runs its nodes on threads of its own has to; and dds_bare
#     (tests/bench/dds_bare.cpp), Cyclone DDS alone with Kestrel's sensor_msgs/msg/Image and
#     QoS, taking in its listener as ddsperf does: its pair, and its publisher to Kestrel's
#     subscriber. Kestrel's pair over dds_bare's pair is Kestrel's cost against Cyclone DDS
#     alone with the same type, as a ratio; dds_bare -> Kestrel over dds_bare's pair is the
#     subscriber's part of it, and Kestrel's pair over dds_bare -> Kestrel the publisher's.
# Sizes: 176x144 mono8 (the AR.Drone's mask) and 640x480 bgr8, as their sensor_msgs/msg/Image
# samples. Prints the figures and the ratios against the targets (throughput >= 0.8x ddsperf's,
# p50 latency <= 1.5x). Uses the build tree $1 (default: build). Takes about 20 minutes.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=$(cd "${1:-$root/build}" && pwd)
kestrel="$build/bin/kestrel"
bare="$build/bin/dds_bare"
[[ -x "$kestrel" ]] || { echo "no $kestrel: build first (make build)" >&2; exit 1; }
[[ -x "$bare" ]] || { echo "no $bare: build first (make build, with the tests)" >&2; exit 1; }
command -v ddsperf >/dev/null || bash "$root/.ci/install-deps"
command -v taskset >/dev/null || { echo "no taskset (util-linux): needed for the pinned rounds" >&2; exit 1; }
export CYCLONEDDS_URI="file://$root/graphs/dds/loopback.xml"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
domain=42
secs=8
rounds=${ROUNDS:-5}
t_rounds=${THROUGHPUT_ROUNDS:-3}

# Two cores this process may use, for the pinned rounds (none: no pinned rounds).
read -r pub_cpu sub_cpu <<< "$(python3 -c "import os; c = sorted(os.sched_getaffinity(0)); print(*c[:2]) if len(c) > 1 else print()")"
pin=""

median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
us() { [[ $1 =~ ^[0-9.]+$ ]] && printf '%.1f' "$1" || printf '?'; }  # a figure, or ? for none
fx() { [[ $1 =~ ^[0-9.]+$ ]] && printf '%.2fx' "$1" || printf '?'; }  # a ratio, or ? for none
med_or() {  # figures -> their median and count, "1.23x (4)", or none
  local n
  n=$(printf '%s\n' $1 | grep -c . || true)
  ((n > 0)) && printf '%.2fx (%s)' "$(printf '%s\n' $1 | median)" "$n" || printf 'none'
}
# a / b, or nothing where either is missing or b is not above 0 (a run that took no sample).
ratio() {
  python3 - "$1" "$2" <<'PY'
import sys
try:
    a, b = float(sys.argv[1]), float(sys.argv[2])
except ValueError:
    sys.exit(0)
if b > 0:
    print(a / b)
PY
}
cpu_s() { awk '{print $1 + $2}' "$1"; }  # user + system seconds from /usr/bin/time -f '%U %S'
jq_() { python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(eval(sys.argv[2]))" "$@"; }

# The pair of Kestrel graphs: a still frame out, samples in.
graphs() {  # width height encoding count (0: endless) max_fps (0: unpaced) queue [executor]
  local pace=""
  [[ $5 == 0 ]] || pace="\"max_fps\": $5,"
  local pub_cpus="" sub_cpus=""
  [[ -z $pin ]] || pub_cpus=", \"cpus\": [$pub_cpu]" sub_cpus=", \"cpus\": [$sub_cpu]"
  cat > "$work/pub.json" <<EOF
{"name": "bench_pub", "executor": {"kind": "${7:-sequential}"$pub_cpus}, "nodes": [
  {"id": "frame", "type": "test_pattern", $pace
   "params": {"width": $1, "height": $2, "encoding": "$3", "pattern": "still", "count": $4}},
  {"id": "pub", "type": "dds_publish", "inputs": {"image": "frame.image"},
   "params": {"topic": "bench/image", "domain": $domain, "wait_readers": 1, "queue": $6}}]}
EOF
  cat > "$work/sub.json" <<EOF
{"name": "bench_sub", "executor": {"kind": "sequential"$sub_cpus}, "nodes": [
  {"id": "sub", "type": "dds_subscribe",
   "params": {"topic": "bench/image", "domain": $domain, "count": $4, "queue": $6,
              "idle_end_s": 5}}]}
EOF
}

kestrel_pair() {  # [publisher's options] -> $work/{sub,pub}_report.json, $work/{pub,sub}.time
  /usr/bin/time -f '%U %S' -o "$work/sub.time" "$kestrel" run "$work/sub.json" --log-level warn \
    --stats-interval 1 --report "$work/sub_report.json" >/dev/null &
  local sub=$!
  /usr/bin/time -f '%U %S' -o "$work/pub.time" "$kestrel" run "$work/pub.json" --log-level warn \
    --report "$work/pub_report.json" "$@" >/dev/null
  wait $sub
}

# The subscriber's samples a second, as ddsperf counts its own: the median of the one-second
# intervals of the run report's series from the third second of samples on (the second the
# first came in is the first), the stream's last, partial one left out.
kestrel_rate() {  # report -> samples/s
  python3 - "$1" <<'PY'
import json, statistics, sys
series = json.load(open(sys.argv[1]))["series"]
points = [(p["t_s"], p["nodes"]["sub"]["metrics"].get("samples", 0)) for p in series]
# Interval i runs from point i to i + 1; a short one (the run's last) is no second.
rates = [(n1 - n0) / (t1 - t0) if t1 - t0 > 0.5 else None
         for (t0, n0), (t1, n1) in zip(points, points[1:])]
came = [i for i, (_, n) in enumerate(points) if n > 0]
# The interval the first sample came in (-1: before the series' first point), then one more.
first = came[0] - 1 if came else len(rates)
# The stream's last interval (partial): the last whose count grew.
last = max([i for i, (_, n) in enumerate(points[1:]) if n > points[i][1]], default=0)
steady = [r for r in rates[first + 2:last] if r is not None]
print(statistics.median_low(steady) if steady else 0)  # as the shell's median() picks
PY
}

# One throughput try of the Kestrel pair: sets k_rate (samples/s, as kestrel_rate counts),
# k_mean (the whole run's), k_cpu (both processes, µs a sample), k_batched and k_lingered (%
# of the samples sent); false (and a line) when no sample went through.
kestrel_throughput() {  # width height encoding queue executor
  graphs "$1" "$2" "$3" 0 0 "$4" "$5"
  # Called from a condition, where set -e does not act: a failed run must not leave the
  # last try's reports to be read as its own.
  rm -f "$work"/{sub,pub}_report.json "$work"/{sub,pub}.time
  local count sent
  if ! kestrel_pair --duration $secs ||
     ! count=$(jq_ "$work/sub_report.json" "r['nodes']['sub']['metrics']['samples']") ||
     ! sent=$(jq_ "$work/pub_report.json" "r['nodes']['pub']['metrics']['samples']"); then
    echo "  ${1}x${2} try: a run failed (publisher $5, queue $4)"
    return 1
  fi
  if [[ $count == 0 || $sent == 0 ]]; then
    echo "  ${1}x${2} try: no samples (publisher $5, queue $4; sent $sent, took $count)"
    return 1
  fi
  k_rate=$(kestrel_rate "$work/sub_report.json")
  k_mean=$(jq_ "$work/sub_report.json" "r['nodes']['sub']['metrics']['rate_hz']")
  k_cpu=$(python3 -c "print(($(cpu_s "$work/pub.time") + $(cpu_s "$work/sub.time")) * 1e6 / $count)")
  k_batched=$((100 * $(jq_ "$work/pub_report.json" "r['nodes']['pub']['metrics']['batched']") / sent))
  k_lingered=$((100 * $(jq_ "$work/pub_report.json" "r['nodes']['pub']['metrics']['lingered']") / sent))
}

ddsperf_throughput() {  # size -> "rate_per_s cpu_us_per_sample"
  local sub_pin=() pub_pin=()
  [[ -z $pin ]] || sub_pin=(taskset -c "$sub_cpu") pub_pin=(taskset -c "$pub_cpu")
  "${sub_pin[@]}" /usr/bin/time -f '%U %S' -o "$work/dsub.time" \
    ddsperf -i $domain -D $secs -T KS sub > "$work/dsub.log" 2>&1 &
  local sub=$!
  "${pub_pin[@]}" /usr/bin/time -f '%U %S' -o "$work/dpub.time" \
    ddsperf -i $domain -D $secs -T KS pub size "$1" > /dev/null 2>&1
  wait $sub
  # Seconds 3.. of the sub's per-second lines: "delta N" samples in that second.
  local rate total
  rate=$(awk '/size/ && $2 + 0 >= 3 {for (i = 1; i < NF; i++) if ($i == "delta") print $(i + 1)}' \
    "$work/dsub.log" | median)
  total=$(awk '/size/ {for (i = 1; i < NF; i++) if ($i == "total") t = $(i + 1)} END {print t}' \
    "$work/dsub.log")
  echo "$rate $(python3 -c "print(($(cpu_s "$work/dpub.time") + $(cpu_s "$work/dsub.time")) * 1e6 / $total)")"
}

# The median of the per-second "KEY" lines' PCT field from second 3 on, in µs.
ddsperf_pct() {  # log key pct
  awk -v key="$2" -v pct="$3" '$0 ~ key && $2 + 0 >= 3 {
      for (i = 1; i < NF; i++) if ($i == pct) print $(i + 1) }' "$1" | tr -d 'us' | median
}

# size [waitset] -> "p50_us p99_us", publish -> the take: in the listener, or with `waitset`
# on a thread of ddsperf's own that a waitset wakes.
ddsperf_one_way() {
  ddsperf -i $domain -D $secs -l sub ${2:-} > "$work/lsub.log" 2>&1 &
  local sub=$!
  ddsperf -i $domain -D $secs pub 100Hz size "$1" > /dev/null 2>&1
  wait $sub || true
  echo "$(ddsperf_pct "$work/lsub.log" sublat 50%) $(ddsperf_pct "$work/lsub.log" sublat 99%)"
}

# report count -> "p50_us p99_us" of the subscriber's latency, or nothing for a run that took
# fewer than `count` samples.
kestrel_latency() {
  jq_ "$1" "'%g %g' % (r['nodes']['sub']['latency_ns']['p50'] / 1e3, r['nodes']['sub']['latency_ns']['p99'] / 1e3) if r['nodes']['sub']['metrics']['samples'] == $2 else ''" \
    2>/dev/null || true
}

# dds_bare's publisher at 100 Hz, 600 samples, to its own subscriber ("p50_us p99_us"), or to
# Kestrel's (bare_to_kestrel: its graph from graphs(), the run report's figures).
bare_pub() {  # width height channels
  "$bare" pub $domain rt/bench/image "$1" "$2" "$3" 600 100 8 > /dev/null
}
# A run that took fewer than all 600 gives no figure. Kestrel's subscriber waits without end
# for a first publisher, so it is stopped if dds_bare's publisher failed.
bare_pair() {  # width height channels -> "p50_us p99_us"
  rm -f "$work/bare.out"
  "$bare" sub $domain rt/bench/image 600 8 > "$work/bare.out" &
  local sub=$!
  bare_pub "$@" || true
  wait $sub || true
  awk '$1 == "samples" && $2 == 600 {print $4, $6}' "$work/bare.out" 2>/dev/null || true
}
bare_to_kestrel() {  # width height channels -> "p50_us p99_us"
  rm -f "$work/sub_report.json"
  "$kestrel" run "$work/sub.json" --log-level warn --report "$work/sub_report.json" >/dev/null &
  local sub=$!
  bare_pub "$@" || kill $sub 2>/dev/null || true
  wait $sub || true
  kestrel_latency "$work/sub_report.json" 600
}

ddsperf_ping() {  # size -> "p50_us p99_us" as ddsperf prints them: half the round trip
  ddsperf -i $domain -D $secs pong > /dev/null 2>&1 &
  local pong=$!
  ddsperf -i $domain -D $secs ping 100Hz size "$1" > "$work/ping.log" 2>&1
  wait $pong || true
  echo "$(ddsperf_pct "$work/ping.log" ' mean ' 50%) $(ddsperf_pct "$work/ping.log" ' mean ' 99%)"
}

printf '%-22s %14s %14s %10s %12s %12s %8s\n' "" "samples/s" "ddsperf" "ratio" "cpu us/smp" \
  "ddsperf" ""
for spec in "176 144 mono8" "640 480 bgr8"; do
  read -r w h enc <<< "$spec"
  ch=$([[ $enc == bgr8 ]] && echo 3 || echo 1)
  # The sample ddsperf sends: the same bytes as the Image's CDR (header and fields, ~52 bytes,
  # plus the pixels).
  size=$((w * h * ch + 56))
  best_rate=0 best_q=0 best_ex=""
  for ex in sequential pipelined; do
    for q in 8 32; do
      if kestrel_throughput "$w" "$h" "$enc" "$q" "$ex"; then
        printf '%-22s %14.0f %14s %10s %12.1f %12s   (publisher %s, queue %s; whole-run mean %.0f/s; %s%% batched, %s%% lingered)\n' \
          "  ${w}x${h} try" "$k_rate" "" "" "$k_cpu" "" "$ex" "$q" "$k_mean" "$k_batched" "$k_lingered"
        if python3 -c "import sys; sys.exit(0 if $k_rate > $best_rate else 1)"; then
          best_rate=$k_rate best_q=$q best_ex=$ex
        fi
      fi
    done
  done
  if [[ -z $best_ex ]]; then
    echo "${w}x${h} $enc: no try got a sample through; no rounds for this size"
    continue
  fi
  # The best of the tries against ddsperf in the same minutes: t_rounds rounds, each one run
  # of both, who goes first alternating; the ratio is the median of the rounds' ratios.
  # A round where either side got nothing through is printed and left out of the medians
  # (the low median, as median() picks, for an even count). Twice: with the processes where
  # the scheduler puts them, then each pinned to a core of its own (Kestrel's by its graphs'
  # executor.cpus, ddsperf's by taskset), publisher on one, subscriber on the other.
  for pin in "" ${pub_cpu:+1}; do
    # Pinned, each process has one core: the publisher's graph runs sequential there (a
    # pipelined one would put its two threads on one core), with the queue picked unpinned.
    placement=$([[ -z $pin ]] && echo "unpinned" ||
      echo "pinned: publisher on cpu $pub_cpu, subscriber on cpu $sub_cpu")
    ex=$([[ -z $pin ]] && echo "$best_ex" || echo sequential)
    ratios="" k_rates="" d_rates="" k_cpus="" d_cpus="" counted=0
    for r in $(seq "$t_rounds"); do
      k_ok=1 drate=0 dcpu=0
      for who in $( ((r % 2)) && echo "kestrel ddsperf" || echo "ddsperf kestrel"); do
        if [[ $who == ddsperf ]]; then
          read -r drate dcpu <<< "$(ddsperf_throughput $size)" || true
        elif ! kestrel_throughput "$w" "$h" "$enc" "$best_q" "$ex"; then
          k_ok=0
        fi
      done
      [[ ${drate:-} =~ ^[0-9.]+$ && ${dcpu:-} =~ ^[0-9.]+$ ]] || drate=0 dcpu=0
      why=""
      ((k_ok)) || why="Kestrel's run failed"
      python3 -c "import sys; sys.exit(0 if $drate > 0 else 1)" || why="${why:+$why; }ddsperf got no samples"
      if [[ -n $why ]]; then
        echo "  throughput, round $r${pin:+, pinned}: $why; left out"
        continue
      fi
      ratio=$(python3 -c "print($k_rate / $drate)")
      ratios="$ratios $ratio" k_rates="$k_rates $k_rate" d_rates="$d_rates $drate"
      k_cpus="$k_cpus $k_cpu" d_cpus="$d_cpus $dcpu"
      counted=$((counted + 1))
      printf '%-22s %14.0f %14.0f %9.2fx %12.1f %12.1f\n' "  round $r${pin:+, pinned}" "$k_rate" \
        "$drate" "$ratio" "$k_cpu" "$dcpu"
    done
    if ((counted == 0)); then
      echo "${w}x${h} $enc: no round counted ($placement)"
    else
      printf '%-22s %14.0f %14.0f %9.2fx %12.1f %12.1f   (publisher %s, queue %s; medians of %s rounds; target >= 0.8x; %s)\n' \
        "${w}x${h} $enc" "$(printf '%s\n' $k_rates | median)" "$(printf '%s\n' $d_rates | median)" \
        "$(printf '%s\n' $ratios | median)" "$(printf '%s\n' $k_cpus | median)" \
        "$(printf '%s\n' $d_cpus | median)" "$ex" "$best_q" "$counted" "$placement"
    fi
  done
  pin=""
  ratios="" w_ratios="" b_ratios="" sub_parts="" pub_parts=""
  for r in $(seq "$rounds"); do
    graphs "$w" "$h" "$enc" 600 100 8
    kestrel_pair
    read -r kp50 kp99 <<< "$(kestrel_latency "$work/sub_report.json" 600)"
    read -r dp50 dp99 <<< "$(ddsperf_one_way $size)"
    read -r wp50 wp99 <<< "$(ddsperf_one_way $size waitset)"
    read -r bp50 bp99 <<< "$(bare_pair "$w" "$h" "$ch")"
    read -r bk50 bk99 <<< "$(bare_to_kestrel "$w" "$h" "$ch")"
    ratio=$(ratio "${kp50:-}" "${dp50:-}")
    if [[ -z $ratio ]]; then
      echo "  latency, round $r: Kestrel's run took fewer than its 600 samples, or ddsperf's none; left out"
      continue
    fi
    ratios="$ratios $ratio"
    # The parts, each from this round's runs; a run that gave no figure leaves its ratios out.
    # Each median below is over the rounds that have its two figures (their count printed),
    # so the medians of the two parts need not multiply to the median of the whole.
    wr=$(ratio "$kp50" "${wp50:-}") br=$(ratio "$kp50" "${bp50:-}")
    sp=$(ratio "${bk50:-}" "${bp50:-}") pp=$(ratio "$kp50" "${bk50:-}")
    w_ratios="$w_ratios $wr" b_ratios="$b_ratios $br" sub_parts="$sub_parts $sp" pub_parts="$pub_parts $pp"
    printf '%-22s p50 %8.1f us  p99 %8.1f us | ddsperf one way p50 %8.1f us  p99 %8.1f us | %.2fx\n' \
      "  latency, round $r" "$kp50" "$kp99" "$dp50" "$dp99" "$ratio"
    printf '%-22s ddsperf waitset p50 %s us  p99 %s us | dds_bare pair p50 %s us  p99 %s us | dds_bare -> Kestrel p50 %s us  p99 %s us\n' \
      "" "$(us "${wp50:-}")" "$(us "${wp99:-}")" "$(us "${bp50:-}")" "$(us "${bp99:-}")" \
      "$(us "${bk50:-}")" "$(us "${bk99:-}")"
    printf '%-22s Kestrel / waitset %s, Kestrel / dds_bare %s = subscriber %s x publisher %s\n' \
      "" "$(fx "$wr")" "$(fx "$br")" "$(fx "$sp")" "$(fx "$pp")"
  done
  read -r pp50 pp99 <<< "$(ddsperf_ping $size)"
  counted=$(printf '%s\n' $ratios | grep -c . || true)
  if ((counted == 0)); then
    echo "  latency at 100 Hz: no round counted"
  else
    printf '%-22s p50 ratio %.2fx, the median of %s rounds (target <= 1.5x); ddsperf ping/pong: p50 %s us  p99 %s us\n' \
      "  latency at 100 Hz" "$(printf '%s\n' $ratios | median)" "$counted" "$(us "${pp50:-}")" \
      "$(us "${pp99:-}")"
  fi
  printf '%-22s medians over the rounds (rounds): Kestrel / ddsperf waitset %s; Kestrel / dds_bare %s; the subscriber, dds_bare -> Kestrel / dds_bare, %s; the publisher, Kestrel / dds_bare -> Kestrel, %s\n' \
    "" "$(med_or "$w_ratios")" "$(med_or "$b_ratios")" "$(med_or "$sub_parts")" "$(med_or "$pub_parts")"
done
