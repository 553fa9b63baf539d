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
# One ajv run per schema for all its files (a run costs a second of start-up and schema
# compile); ajv prints "FILE valid" or "FILE invalid" for each, and each must say what is
# expected of it.
check() {  # schema "pass files..." "fail files..."
  local schema=$1 pass=($2) fail=($3) out args=() f
  for f in "${pass[@]}" "${fail[@]}"; do args+=(-d "$f"); done
  out=$("$ajv" validate --spec=draft7 --strict=false --all-errors -s "$schema" "${args[@]}" 2>&1)
  for f in "${pass[@]}"; do verdict "$f" valid pass "$out"; done
  for f in "${fail[@]}"; do verdict "$f" invalid fail "$out"; done
}
verdict() {  # file word(valid|invalid) want output
  if grep -qxF "$1 $2" <<<"$4"; then
    echo "ok ($3 as expected): $1"
  else
    echo "FAIL: expected $1 to $3 the schema $(basename "$schema"); ajv said:"
    echo "$4"
    failures=$((failures + 1))
  fi
}
invalid="$root/tests/graphs/invalid"
check "$schema" "$(echo "$root"/graphs/*.json "$root"/tests/graphs/*.json)" \
  "$invalid/unknown_type.json $invalid/bad_param.json $invalid/unknown_key.json"
schema="$root/schemas/glvq_model.schema.json"
check "$schema" "$(echo "$root"/graphs/models/*.json)" "$invalid/bad_model.json"
echo "$failures schema check(s) failed"
[[ $failures -eq 0 ]]
