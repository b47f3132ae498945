#!/usr/bin/env bash
# One line per fuzz target from the logs of fuzz/run.sh: run time, executions, speed, coverage,
# corpus size after minimisation and crashes found (files in fuzz/artifacts/<target>/).
#   bash fuzz/stats.sh [LOG_DIR]
cd "$(dirname "$0")"
LOGS=${1:-logs}
printf '| target | seconds | executions | exec/s | coverage (edges) | features | corpus after cmin | crashes |\n'
printf '|---|---|---|---|---|---|---|---|\n'
for f in "$LOGS"/*.log; do
  case $f in *.cmin.log) continue ;; esac
  t=$(basename "$f" .log)
  secs=$(grep -E "^Done [0-9]+ runs in" "$f" | tail -1 | awk '{print $5}')
  runs=$(grep -E "^stat::number_of_executed_units" "$f" | tail -1 | awk '{print $2}')
  eps=$(grep -E "^stat::average_exec_per_sec" "$f" | tail -1 | awk '{print $2}')
  last=$(grep -E "^#[0-9]+[[:space:]]+(DONE|INITED)" "$f" | tail -1)
  cov=$(echo "$last" | grep -oE "cov: [0-9]+" | awk '{print $2}')
  ft=$(echo "$last" | grep -oE "ft: [0-9]+" | awk '{print $2}')
  after=$(grep -oE "[0-9]+ inputs after cmin" "$f" | awk '{print $1}')
  crashes=$(find "artifacts/$t" -type f 2>/dev/null | wc -l)
  errors=$(grep -cE "==ERROR|panicked at|deadly signal" "$f")
  printf '| %s | %s | %s | %s | %s | %s | %s | %s |\n' "$t" "${secs:--}" "${runs:--}" "${eps:--}" \
    "${cov:--}" "${ft:--}" "${after:--}" "$((crashes + errors))"
done
