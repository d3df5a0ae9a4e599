#!/usr/bin/env bash
# The paper's L-Goal ablations at CPU scale (docs/ablations.md): slot filter off, 8 object tokens and
# slot carryover off, each for ORC and OC, trained on the main table's L-Goal data with its budget,
# served and evaluated with 20 trials per task, then the three tables beside the paper's.
#
#   bash pipelines/ablations.sh [train|eval|table|cost|all]     (default: all)
#
# Run pipelines/main_table.sh (at least `SUITES=libero_goal ... data train eval`) first: the "with"
# and "4 tokens" columns are its L-Goal ORC and OC, and every ablation reads its data, its stage 1
# and its budget (steps, batch, window, lr are read from the main checkpoints' training.json, so they
# cannot drift from it; s1-nocarry, on the main stage 1's budget and clean demos, trains before the main
# ORC exists). Training stops (exit 4) while the data on this machine is not what the main table's
# annotation records say. Every step resumes where it stopped and finished steps are skipped, so the
# script may be killed at any point (`timeout 2h bash pipelines/ablations.sh`) and run again.
#
# Which ablations retrain stage 1:
#   kept 8      no: stage 1 supervises all 16 slots and its loss never reads which of them the filter
#               keeps, so its weights do not depend on the kept count; stage 2 starts from the main s1.
#   filter off  no: every one of the 16 slots then reaches the decoder, and stage 1 already supervises
#               every slot (boxes, masks, objectness, tracking) whatever the filter keeps; a stage 1 run
#               with the filter off computes the same loss, so it would repeat the main s1. Its
#               relevance head is still trained and goes unused. The same model fills the 16-token
#               column: the filter keeping 16 of 16 slots passes the same slots in the same order.
#   carryover   yes: with carryover off each frame's slots start again from noise, in stage 1 as when
#     off       serving, so slot attention and the tracking loss learn slots that never see the
#               previous frame; the main s1 learned to refine carried slots. s1-nocarry is trained on
#               the same data with the same stage-1 budget, then ORC and OC on it.
# Each ablated checkpoint's card says which stage 1 it was built on and why (card_note below).
set -euo pipefail
cd "$(dirname "$0")/.."

WHAT=${1:-all}
RUNS=${RUNS:-checkpoints/main_table}   # as pipelines/main_table.sh: its libero_goal/ holds s1, orc, oc
SUITE=libero_goal                      # the paper's ablations are on L-Goal only
MAIN=$RUNS/$SUITE
ABL=${ABL:-$MAIN/ablations}            # ablated checkpoints and their evaluation folders
TRIALS=${TRIALS:-20}
WORKERS=${WORKERS:-2}
ABLATIONS="nofilter kept8 nocarry"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl} LP_NUM_THREADS=1 HF_HUB_OFFLINE=1

source pipelines/lib/checkpoints.sh  # finished_on, trained_data, budget, data_whole

# "slots relation_queries" of the main stage 1's config.json (16 and 16 on L-Goal).
shape() {
  python3 -c 'import json, sys; c = json.load(open(sys.argv[1] + "/config.json")); print(c["num_slots"], c["num_relation_queries"])' "$1"
}

# Write, once, which stage 1 checkpoint $1 was built on and why into its card, after the line that
# re-rendering keeps (slotvla.train.card.EVAL_MARKER).
card_note() {
  python3 - "$1" "$2" <<'PY'
import sys
from pathlib import Path
card, note = Path(sys.argv[1]) / "README.md", sys.argv[2]
marker = "<!-- evaluation: kept when the card is re-rendered -->"
text = card.read_text()
head = "## Stage 1 of this ablation"
if head not in text:
    if marker not in text:
        sys.exit(f"{card}: no line {marker!r}; expected a card written by `slotvla train`")
    card.write_text(text.replace(marker, f"{marker}\n\n{head}\n\n{note}\n", 1))
PY
}

# Has folder $1 an evaluation of every task with $TRIALS trials (summary.json complete)?
evaluated() {
  python3 - "$1" "$TRIALS" <<'PY'
import json, sys
from pathlib import Path
path = Path(sys.argv[1]) / "summary.json"
s = json.loads(path.read_text()) if path.is_file() else {}
ok = s.get("complete") and all(t["episodes"] >= int(sys.argv[2]) for t in s.get("per_task", {}).values())
sys.exit(0 if ok and len(s["per_task"]) == 10 else 1)
PY
}

flags_of() {  # the model flags that make ablation $1
  case $1 in
    nofilter) echo --no-filter ;;
    kept8) echo --kept-slots 8 ;;
    nocarry) echo ;;  # carried by its own stage 1's config
  esac
}

stage1_note() {
  case $1 in
    nofilter) echo "Not retrained: built on the main table's L-Goal stage 1 (\`$MAIN/s1\`). With the filter off all of its slots reach the decoder, and stage 1 already supervises every slot (boxes, masks, objectness, tracking) whatever the filter keeps: its loss never reads the filter's choice, so a stage 1 run with the filter off would compute the same weights. The filter's relevance head is trained there and unused here." ;;
    kept8) echo "Not retrained: built on the main table's L-Goal stage 1 (\`$MAIN/s1\`). Stage 1 supervises all slots and its loss never reads which of them the filter keeps, so its weights do not depend on the kept count." ;;
    nocarry) echo "Retrained with carryover off (\`$ABL/s1-nocarry\`, the main stage 1's data and budget): without carryover each frame's slots start again from noise, in stage 1 as when serving, so slot attention and the tracking loss learn slots that never see the previous frame, where the main stage 1 learned to refine carried slots." ;;
  esac
}

# Stop (exit 4) unless the annotated folders $1 (comma-separated `--data`) on this machine are the
# ones the main table's records say: the data is not in git, and an annotation cut short on this clone
# would have the ablations train on part of the demos.
data_ready() {
  local missing
  missing=$(data_whole "$MAIN" "$1") && return 0
  echo "ablations.sh: the L-Goal data is not finished (not as $missing recorded): run 'SUITES=$SUITE bash pipelines/main_table.sh data' to its end first" >&2
  exit 4
}

train() {
  local s1 s2 main_shape s1_steps s1_batch s1_window s1_lr s1_rank s1_mobj s1_mrel s2_steps s2_batch s2_window s2_lr slots queries
  s1=$(budget "$MAIN/s1" 1)  # a failure here stops the script (set -e), where `read < <(...)` would not
  main_shape=$(shape "$MAIN/s1")
  read -r s1_steps s1_batch s1_window s1_lr s1_rank s1_mobj s1_mrel <<< "$s1"
  read -r slots queries <<< "$main_shape"
  local s1_roots roots
  s1_roots=$(trained_data "$MAIN/s1" 1)  # the main table's stage-1 data (its clean demos)
  data_ready "$s1_roots"
  finished_on "$ABL/s1-nocarry" 1 "$s1_roots" "$s1_steps" "$s1_batch" "$s1_window" || slotvla train --stage 1 --data "$s1_roots" --suites "$SUITE" \
    --batch-size "$s1_batch" --window "$s1_window" \
    --variant orc --slots "$slots" --relation-queries "$queries" --kept-slots 4 --no-carryover \
    --steps "$s1_steps" --lr "$s1_lr" --relevance-rank "$s1_rank" --match-objectness "$s1_mobj" \
    --match-relevance "$s1_mrel" --out "$ABL/s1-nocarry"
  # stage 2 takes the main ORC's budget and data, so it waits for that ORC; s1-nocarry above did not
  s2=$(budget "$MAIN/orc" 2)
  read -r s2_steps s2_batch s2_window s2_lr _ _ _ <<< "$s2"
  roots=$(trained_data "$MAIN/orc" 2)    # the main table's stage-2 data, noisy demos included
  data_ready "$roots"
  local data=(--data "$roots" --suites "$SUITE")
  for ablation in $ABLATIONS; do
    local init=$MAIN/s1
    [ "$ablation" = nocarry ] && init=$ABL/s1-nocarry
    local common=("${data[@]}" --batch-size "$s2_batch" --window "$s2_window" --init "$init" --steps "$s2_steps" --lr "$s2_lr")
    # shellcheck disable=SC2046  # flags_of prints zero to two words
    finished_on "$ABL/orc-$ablation" 2 "$roots" "$s2_steps" "$s2_batch" "$s2_window" || slotvla train --stage 2 "${common[@]}" $(flags_of "$ablation") \
      --out "$ABL/orc-$ablation"
    # shellcheck disable=SC2046
    finished_on "$ABL/oc-$ablation" 2 "$roots" "$s2_steps" "$s2_batch" "$s2_window" || slotvla train --stage 2 "${common[@]}" --as-variant oc $(flags_of "$ablation") \
      --out "$ABL/oc-$ablation"
    card_note "$ABL/orc-$ablation" "$(stage1_note "$ablation")"
    card_note "$ABL/oc-$ablation" "$(stage1_note "$ablation")"
  done
}

evaluate() {
  for ablation in $ABLATIONS; do
    for variant in orc oc; do
      evaluated "$ABL/eval-$variant-$ablation" || python3 -m slotvla_eval.main_job \
        --checkpoint "$ABL/$variant-$ablation" --suite "$SUITE" --trials "$TRIALS" --workers "$WORKERS" \
        --out "$ABL/eval-$variant-$ablation"
    done
  done
}

runs() {  # the evaluation folders of the three tables: the main L-Goal ORC and OC, then the ablations
  echo "$MAIN/eval-orc" "$MAIN/eval-oc"
  for ablation in $ABLATIONS; do echo "$ABL/eval-orc-$ablation" "$ABL/eval-oc-$ablation"; done
}

table() {
  # shellcheck disable=SC2046  # runs prints folder names without spaces
  slotvla eval-table --layout ablations $(runs)
}

# CPU hours of each training and evaluation of the ablations (pipelines/lib/cost.py says from what).
cost() {
  python3 pipelines/lib/cost.py "$(dirname "$ABL")" "$(basename "$ABL")"
}

case $WHAT in
  train) train ;;
  eval) evaluate ;;
  table) table ;;
  cost) cost ;;
  all) train; evaluate; table ;;  # not &&: that would turn set -e off inside the steps
  *) echo "usage: $0 [train|eval|table|cost|all], got '$WHAT'" >&2; exit 2 ;;
esac
