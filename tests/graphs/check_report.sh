#!/usr/bin/env bash
# A real run's --report validates against schemas/report.schema.json (ajv), a broken report
# does not, and the HTML page renders in headless Chromium without console errors.
set -euo pipefail
root=$1 runner=$2 ajv=$3
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
"$runner" run "$root/tests/graphs/loop.json" --stats-interval 0.02 --log-level warn \
  --report "$out/run.json" --html "$out/run.html" --trace "$out/trace.json" >/dev/null
validate() { "$ajv" validate --spec=draft7 --strict=false -s "$root/schemas/report.schema.json" -d "$1" >/dev/null 2>&1; }
validate "$out/run.json" || { "$ajv" validate --spec=draft7 --strict=false -s "$root/schemas/report.schema.json" -d "$out/run.json"; exit 1; }
python3 - "$out/run.json" "$out/bad.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
assert len(r["series"]) >= 2, "expected several samples"
assert r["nodes"]["inc"]["calls"] == 20, r["nodes"]["inc"]["calls"]
del r["nodes"]["inc"]["cpu_share"]
json.dump(r, open(sys.argv[2], "w"))
PY
if validate "$out/bad.json"; then echo "FAIL: a report without cpu_share validated"; exit 1; fi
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
[[ -n "${KESTREL_KEEP_REPORT:-}" ]] && cp "$out/run.png" "$out/run.html" "$KESTREL_KEEP_REPORT"/
echo "report ok: schema, HTML in $browser"
