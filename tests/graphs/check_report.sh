#!/usr/bin/env bash
# A real run's --report validates against schemas/report.schema.json (ajv), a broken report
# does not, and the HTML page renders in headless Chromium without console errors. A node's
# start() and stop() are in the report, whose wall time is the process's (against the time
# this script measured); a 10-node chain is drawn inside its panel with every edge label whole.
set -euo pipefail
root=$1 runner=$2 ajv=$3
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
"$runner" run "$root/tests/graphs/loop.json" --stats-interval 0.05 --log-level warn \
  --report "$out/run.json" --html "$out/run.html" --trace "$out/trace.json" >/dev/null
validate() { "$ajv" validate --spec=draft7 --strict=false -s "$root/schemas/report.schema.json" -d "$1" >/dev/null 2>&1; }
validate "$out/run.json" || { "$ajv" validate --spec=draft7 --strict=false -s "$root/schemas/report.schema.json" -d "$out/run.json"; exit 1; }
# Pinned to a core, under the pool: the report says which.
cpu=$(python3 -c "import os; print(min(os.sched_getaffinity(0)))")
"$runner" run "$root/tests/graphs/loop.json" --log-level warn --set executor.kind=pool \
  --set "executor.cpus=[$cpu]" --report "$out/pinned.json" >/dev/null
validate "$out/pinned.json" || { "$ajv" validate --spec=draft7 --strict=false -s "$root/schemas/report.schema.json" -d "$out/pinned.json"; exit 1; }
python3 -c "import json, sys; g = json.load(open(sys.argv[1]))['graph']; assert g['cpus'] == [$cpu] and g['executor'] == 'pool', g" "$out/pinned.json"
python3 - "$out/run.json" "$out/bad.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert len(r["series"]) >= 2, "expected several samples"
assert r["nodes"]["inc"]["calls"] == 20, r["nodes"]["inc"]["calls"]
del r["nodes"]["inc"]["cpu_share"]
json.dump(r, open(sys.argv[2], "w"))
PY
if validate "$out/bad.json"; then echo "FAIL: a report without cpu_share validated"; exit 1; fi
# start() and stop(): 0.3 s and 0.6 s of CPU in `slow`, 4 MB allocated in stop() by `alloc`,
# which publishes a metric there.
cat >"$out/lifecycle.json" <<'JSON'
{"name": "lifecycle", "executor": {"kind": "sequential"}, "nodes": [
  {"id": "src", "type": "test_counter", "params": {"count": 10, "width": 4, "height": 4}},
  {"id": "slow", "type": "test_slow", "inputs": {"image": "src.image"},
   "params": {"micros": 0, "mode": "busy", "start_micros": 300000, "stop_micros": 600000}},
  {"id": "alloc", "type": "test_alloc", "inputs": {"image": "slow.image"},
   "params": {"bytes": 100, "stop_bytes": 4000000}}]}
JSON
python3 - "$runner" "$out" <<'PY'
import json, subprocess, sys, time
runner, out = sys.argv[1], sys.argv[2]
t0 = time.monotonic()
subprocess.run([runner, "run", out + "/lifecycle.json", "--stats-interval", "0.1", "--log-level", "warn",
                "--report", out + "/lifecycle_run.json"], check=True, stdout=subprocess.DEVNULL)
elapsed = time.monotonic() - t0
r = json.load(open(out + "/lifecycle_run.json"))
p, slow, alloc = r["process"], r["nodes"]["slow"], r["nodes"]["alloc"]
assert slow["start"]["wall_s"] >= 0.3 and slow["stop"]["wall_s"] >= 0.6, (slow["start"], slow["stop"])
assert slow["stop"]["cpu_s"] > 0.1, slow["stop"]
assert p["phases"]["start"]["wall_s"] >= 0.3 and p["phases"]["stop"]["wall_s"] >= 0.6, p["phases"]
# The process's wall: from its exec (start time counted in 10 ms ticks) to the last stop().
phases = sum(v["wall_s"] for v in p["phases"].values())
assert phases <= p["wall_s"] <= elapsed + 0.02, (phases, p["wall_s"], elapsed)
assert p["cpu_s"] >= sum(v["cpu_s"] for v in p["phases"].values()) - 1e-3, p
assert alloc["metrics"]["stop_bytes"] == 4000000, alloc["metrics"]
assert r["series"][-1]["phase"] == "stop" and r["series"][-1]["nodes"]["alloc"]["metrics"]["stop_bytes"] == 4000000
if p["memory_attributed"]:
    assert abs(alloc["stop"]["alloc_bytes"] - 4e6) < 4e4, alloc["stop"]
    assert alloc["peak_live_bytes"] >= 4000000, alloc["peak_live_bytes"]
PY
validate "$out/lifecycle_run.json" || { echo "FAIL: the lifecycle report does not validate"; exit 1; }
# The HTML page made from the saved report is the same page.
"$runner" report "$out/run.json" --html "$out/again.html"
cmp -s "$out/run.html" "$out/again.html" || { echo "FAIL: kestrel report made another page"; exit 1; }
browser=$(command -v chromium || command -v chromium-browser || true)
if [[ -z "$browser" ]]; then
  echo "SKIP browser check: chromium is not installed (.ci/install-deps installs it)"
  exit 0
fi
dom=$("$browser" --headless --no-sandbox --disable-gpu --enable-logging=stderr --v=0 \
  --virtual-time-budget=3000 --dump-dom "file://$out/run.html" 2>"$out/console.txt")
if grep -E "Uncaught|CONSOLE.*(Error|error)" "$out/console.txt"; then echo "FAIL: console errors"; exit 1; fi
grep -q "<polyline" <<<"$dom" || { echo "FAIL: no plot was drawn"; exit 1; }
grep -q "<td>inc</td><td>test_scale</td><td>20</td>" <<<"$dom" || { echo "FAIL: no node table"; exit 1; }
"$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,1800 \
  --screenshot="$out/run.png" "file://$out/run.html" >/dev/null 2>&1
[[ $(stat -c %s "$out/run.png") -gt 20000 ]] || { echo "FAIL: the page rendered empty"; exit 1; }
# A 10-node chain: drawn inside its panel, in a wide window and in a narrow one (where the
# columns wrap), every edge label whole, inside the drawing and clear of every box.
python3 - "$out/chain10.json" <<'PY'
import json, sys
nodes = [{"id": "source", "type": "test_counter", "params": {"count": 5}}]
for i in range(1, 10):
    nodes.append({"id": "stage%d" % i, "type": "test_pass", "inputs": {"image": nodes[-1]["id"] + ".image"}})
json.dump({"name": "chain10", "executor": {"kind": "sequential"}, "nodes": nodes}, open(sys.argv[1], "w"))
PY
"$runner" run "$out/chain10.json" --log-level warn --html "$out/chain10.html" >/dev/null
python3 - "$out/chain10.html" "$out/chain10_check.html" <<'PY'
import sys
page = open(sys.argv[1]).read()
check = """<script>
(function () {
  const panel = document.getElementById("graph"), svg = panel.querySelector("svg"), bad = [];
  const P = panel.getBoundingClientRect(), S = svg.getBoundingClientRect();
  const inside = (b, o) => b.left >= o.left - 0.5 && b.right <= o.right + 0.5 && b.top >= o.top - 0.5 && b.bottom <= o.bottom + 0.5;
  if (!inside(S, P)) bad.push("drawing " + S.left + ".." + S.right + " outside panel " + P.left + ".." + P.right);
  const boxes = [...svg.querySelectorAll("rect[data-node]")].map(r => r.getBoundingClientRect());
  if (boxes.length !== R.graph.nodes.length) bad.push(boxes.length + " boxes");
  for (const b of boxes) if (!inside(b, P)) bad.push("a box outside the panel");
  const labels = [...svg.querySelectorAll("text.edge-label")];
  const want = R.graph.edges.map(e => e.from_port + "\u2192" + e.to_port).sort().join(" ");
  if (labels.map(t => t.textContent).sort().join(" ") !== want) bad.push("labels are not the edges'");
  for (const t of labels) {
    const b = t.getBoundingClientRect();
    if (!inside(b, S)) bad.push("label " + t.textContent + " cut at the drawing's edge");
    for (const r of boxes)
      if (b.left < r.right && b.right > r.left && b.top < r.bottom && b.bottom > r.top) bad.push("label " + t.textContent + " under a box");
  }
  const pre = document.createElement("pre");
  pre.textContent = bad.length ? "LAYOUT FAIL: " + bad.join("; ") : "LAYOUT OK: " + labels.length + " labels";
  document.body.appendChild(pre);
})();
</script></body>"""
i = page.rindex("</body>")
open(sys.argv[2], "w").write(page[:i] + check + page[i + len("</body>"):])
PY
for width in 1280 700; do
  layout=$("$browser" --headless --no-sandbox --disable-gpu --window-size=$width,1800 \
    --virtual-time-budget=3000 --dump-dom "file://$out/chain10_check.html" 2>/dev/null | grep -o "<pre>LAYOUT [^<]*" || true)
  [[ $layout == "<pre>LAYOUT OK: 9 labels" ]] || { echo "FAIL: 10-node chain at ${width} px: ${layout:-no check ran}"; exit 1; }
done
"$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1280,1000 \
  --screenshot="$out/chain10.png" "file://$out/chain10.html" >/dev/null 2>&1
[[ -n "${KESTREL_KEEP_REPORT:-}" ]] && cp "$out/run.png" "$out/run.html" "$out/chain10.png" "$out/chain10.html" "$KESTREL_KEEP_REPORT"/
echo "report ok: schema, HTML in $browser"
