#!/usr/bin/env bash
# Validates graph files against the committed JSON Schema with a real validator (ajv):
# every graphs/*.json and every valid test fixture must pass; the fixtures a schema can
# catch (unknown type, wrong param type, unknown key) must fail. Shipped models pass the
# model schema; a broken model fails it.
set -u
root=$1
ajv=$2
schema="$root/schemas/graph.schema.json"
if [[ ! -x "$ajv" ]]; then
  echo "ajv not found at $ajv: run .ci/install-deps" >&2
  exit 1
fi
failures=0
check() {  # expect(pass|fail) file
  local want=$1 file=$2 out
  out=$("$ajv" validate --spec=draft7 --strict=false --all-errors -s "$schema" -d "$file" 2>&1)
  local rc=$?
  if [[ $want == pass && $rc -ne 0 ]] || [[ $want == fail && $rc -eq 0 ]]; then
    echo "FAIL: expected $file to $want the schema; ajv said:"
    echo "$out"
    failures=$((failures + 1))
  else
    echo "ok ($want as expected): $file"
  fi
}
for f in "$root"/graphs/*.json "$root"/tests/graphs/*.json; do check pass "$f"; done
for f in unknown_type bad_param unknown_key; do check fail "$root/tests/graphs/invalid/$f.json"; done
schema="$root/schemas/glvq_model.schema.json"
for f in "$root"/graphs/models/*.json; do check pass "$f"; done
check fail "$root/tests/graphs/invalid/bad_model.json"
echo "$failures schema check(s) failed"
[[ $failures -eq 0 ]]
