#!/usr/bin/env bash
# The paper's main table at CPU scale (docs/main_table.md): for libero_object and libero_goal, 50
# sampled-state expert demos per task and NOISY_PER_TASK more recorded with noise in what runs (DART,
# docs/data.md#noise-injection), their LIBERO+ annotations, one stage 1 shared by ORC and OC,
# ORC / OC / dense with one stage-2 budget, each served and evaluated with 20 trials per task.
#
#   bash pipelines/main_table.sh [data|train|eval|table|cost|status|all]     (default: all)
#
# `status` runs nothing: per suite it says which data, checkpoints and evaluations are done and what
# the next run of `data`, `train` or `eval` would do, from the committed records and the data on disk.
#
# Every step resumes where it stopped and finished steps are skipped, so the script may be killed at
# any point (`timeout 2h bash pipelines/main_table.sh`, SIGTERM, a reboot) and run again to continue.
# Paper configuration per suite: 24 slots and 24 relation queries on L-Object, 16 and 16 on L-Goal,
# 4 kept slots (ORC: 28 and 20 visual tokens; OC: 4).
set -euo pipefail
cd "$(dirname "$0")/.."

WHAT=${1:-all}
DATA=${DATA:-data/main_table}          # demos/, libero_plus/ and their noisy twins *_noise/ (large: not in git)
RUNS=${RUNS:-checkpoints/main_table}   # checkpoints and evaluation folders: in git but for each run's
                                       # train_state_stage*/ (.gitignore), so a finished run or a part-done
                                       # evaluation, once committed, resumes on any clone
SUITES=${SUITES:-"libero_object libero_goal"}
PER_TASK=${PER_TASK:-50}
# noisy demos per task beside the clean ones: 2,000 steps on them doubled the L-Object ORC's successes in
# an A/B (docs/main_table.md#noisy-demos-against-more-clean-training); 0 trains on the clean demos alone
NOISY_PER_TASK=${NOISY_PER_TASK:-25}
ACTION_NOISE=${ACTION_NOISE:-0.4}
GRIPPER_NOISE=${GRIPPER_NOISE:-0.01}
S1_STEPS=${S1_STEPS:-6000}             # stage 1 (shared by ORC and OC)
# stage 1 reads the clean demos alone: on L-Object, with the noisy ones beside them its held-out kept
# cover fell from 0.618 to 0.496 (docs/main_table.md#stage-1); stage 2 and dense read both
S1_DATA=${S1_DATA:-$DATA/libero_plus}
S2_STEPS=${S2_STEPS:-16000}            # stage 2 of ORC and OC, and dense's only stage: one budget in frames;
# on L-Object 16,000 steps took the ORC from 0.57 to 0.62 (docs/main_table.md#stage-2-budget)
# stage 1's objective beyond the paper's (docs/training.md): kept cover 0.25 -> 0.52 in its A/B
S1_MATCH_OBJECTNESS=${S1_MATCH_OBJECTNESS:-1}
S1_MATCH_RELEVANCE=${S1_MATCH_RELEVANCE:-2}
S1_RANK=${S1_RANK:-0}
BATCH=${BATCH:-8}
WINDOW=${WINDOW:-4}
TRIALS=${TRIALS:-20}
WORKERS=${WORKERS:-2}
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl} LP_NUM_THREADS=1 HF_HUB_OFFLINE=1

slots_of() { case $1 in libero_goal) echo 16 ;; *) echo 24 ;; esac; }
max_tries_of() { case $1 in libero_goal) echo 90 ;; *) echo 75 ;; esac; }  # libero_goal task 2: 70% expert

source pipelines/lib/checkpoints.sh  # finished_on, data_whole, ANNOTATED_FOLDERS

data() {
  # The data stays in DATA; what it cost and its statistics go to RUNS, to be committed with the models.
  for suite in $SUITES; do
    mkdir -p "$RUNS/$suite"
    slotvla demos --suite "$suite" --per-task "$PER_TASK" --max-tries "$(max_tries_of "$suite")" \
      --init-states sampled --workers "$WORKERS" --out "$DATA/demos" --json "$RUNS/$suite/demos.json"
    slotvla annotate --demos "$DATA/demos" --suite "$suite" --out "$DATA/libero_plus" --per-task "$PER_TASK" \
      --workers "$WORKERS" --json "$RUNS/$suite/annotate.json"
  done
  if (( NOISY_PER_TASK > 0 )); then
    for suite in $SUITES; do
      # scenes of their own (2000 on; the clean demos have 1000 on), so that no scene is in train under one
      # root and in val under the other; the expert succeeds about half as often under this noise (48% on
      # libero_object): three tries a demo
      slotvla demos --suite "$suite" --per-task "$NOISY_PER_TASK" --max-tries "$(( 3 * NOISY_PER_TASK ))" \
        --init-states sampled --first-state 2000 --action-noise "$ACTION_NOISE" --gripper-noise "$GRIPPER_NOISE" \
        --workers "$WORKERS" --out "$DATA/demos_noise" --json "$RUNS/$suite/demos_noise.json"
      slotvla annotate --demos "$DATA/demos_noise" --suite "$suite" --out "$DATA/libero_plus_noise" \
        --per-task "$NOISY_PER_TASK" --workers "$WORKERS" --json "$RUNS/$suite/annotate_noise.json"
    done
  fi
  # shellcheck disable=SC2086  # SUITES is a list of words
  python3 pipelines/lib/stats_record.py "$RUNS/libero_plus_stats.json" "$DATA/libero_plus" $SUITES
}

# what stage 2 (ORC, OC) and dense read: the clean demos, and the noisy ones beside them
training_data() {
  if (( NOISY_PER_TASK > 0 )); then echo "$DATA/libero_plus,$DATA/libero_plus_noise"; else echo "$DATA/libero_plus"; fi
}

# A checkpoint's data is finished once the annotation runs of the folders it reads (plan_of) wrote their
# records and the data on disk is what they recorded (data_whole): `slotvla annotate` writes its --json
# at the end of a run it completed, so a step cut short (a timeout mid-annotation) has none, and a clone
# whose own annotation was cut short has the records but part of the frames. Training then would read
# part of the demos under the same --data. Each checkpoint waits only for what it reads, so stage 1, on
# the clean demos alone, may train while the noisy ones are still being made.
data_finished() {
  local suite=$1 stage data steps missing
  read -r stage data steps < <(plan_of "$2")
  missing=$(data_whole "$RUNS/$suite" "$data") && return 0
  echo "main_table.sh: $suite's data is not finished (not as $missing recorded): run 'SUITES=$suite bash pipelines/main_table.sh data' to its end first" >&2
  return 1
}

# "root record label" of each annotated root a suite's data makes: its folder under DATA, the record
# `slotvla annotate --json` writes for it under RUNS/<suite>, and a word for it
annotated_roots() {
  echo "${ANNOTATED_FOLDERS[0]}"
  if (( NOISY_PER_TASK > 0 )); then echo "${ANNOTATED_FOLDERS[1]}"; fi
}


# "stage data steps" of checkpoint $1 (s1, orc, oc or dense): what `train` trains it with and judges it by
plan_of() {
  if [[ $1 == s1 ]]; then echo "1 $S1_DATA $S1_STEPS"; else echo "2 $(training_data) $S2_STEPS"; fi
}

# Is checkpoint $2 (s1, orc, oc, dense) of suite $1 trained as plan_of says (finished_on)?
trained() {
  local stage data steps
  read -r stage data steps < <(plan_of "$2")
  finished_on "$RUNS/$1/$2" "$stage" "$data" "$steps" "$BATCH" "$WINDOW"
}

train() {
  for suite in $SUITES; do
    # each checkpoint waits only for the data it reads: stage 1 for the clean demos, the rest for all
    data_finished "$suite" s1 || exit 4
    local n; n=$(slots_of "$suite")
    local common=(--data "$(training_data)" --suites "$suite" --batch-size "$BATCH" --window "$WINDOW")
    trained "$suite" s1 || slotvla train --stage 1 --data "$S1_DATA" --suites "$suite" \
      --batch-size "$BATCH" --window "$WINDOW" --variant orc \
      --slots "$n" --relation-queries "$n" --kept-slots 4 --steps "$S1_STEPS" --lr 3e-4 \
      --match-objectness "$S1_MATCH_OBJECTNESS" --match-relevance "$S1_MATCH_RELEVANCE" --relevance-rank "$S1_RANK" \
      --out "$RUNS/$suite/s1"
    data_finished "$suite" orc || exit 4
    trained "$suite" orc || slotvla train --stage 2 "${common[@]}" --init "$RUNS/$suite/s1" \
      --steps "$S2_STEPS" --lr 1e-3 --out "$RUNS/$suite/orc"
    trained "$suite" oc || slotvla train --stage 2 "${common[@]}" --init "$RUNS/$suite/s1" \
      --as-variant oc --steps "$S2_STEPS" --lr 1e-3 --out "$RUNS/$suite/oc"
    trained "$suite" dense || slotvla train --stage 2 "${common[@]}" --variant dense \
      --steps "$S2_STEPS" --lr 1e-3 --out "$RUNS/$suite/dense"
  done
}

evaluate() {
  for suite in $SUITES; do
    for variant in orc oc dense; do
      local run=(python3 -m slotvla_eval.main_job --checkpoint "$RUNS/$suite/$variant" --suite "$suite" --trials "$TRIALS" \
                 --workers "$WORKERS" --out "$RUNS/$suite/eval-$variant")
      # a finished evaluation of these weights is not served again: that would only rewrite its committed
      # server log and add a server start to its cost
      if python3 pipelines/lib/eval_record.py --finished "$RUNS/$suite/eval-$variant" "$TRIALS" "$RUNS/$suite/$variant"; then
        echo "main_table.sh: $RUNS/$suite/eval-$variant: every episode done with these weights; not served again"
      else
        "${run[@]}"
      fi
      # the checkpoint's card gets the command, its table and its cost
      python3 pipelines/lib/card_evaluation.py "$RUNS/$suite/$variant" "$RUNS/$suite/eval-$variant" "${run[*]}"
    done
  done
}

table() {
  local runs=()
  for suite in $SUITES; do for variant in dense oc orc; do runs+=("$RUNS/$suite/eval-$variant"); done; done
  slotvla eval-table --layout main "${runs[@]}"
}

# What is done and what is left, per suite: the data on disk against its committed records, each
# checkpoint as `train` would judge it (finished_on; none trains before the data it reads is made), and
# each evaluation folder's episodes (pipelines/lib/eval_record.py; `eval` stops at a checkpoint not trained).
status() {
  local suite msg rc roots entry root record label waits n stage data steps
  mapfile -t roots < <(annotated_roots)
  for suite in $SUITES; do
    echo "$suite:"
    for entry in "${roots[@]}"; do
      read -r root record label <<< "$entry"
      if msg=$(python3 pipelines/lib/annotation_record.py "$RUNS/$suite/$record" "$DATA/$root" 2>&1); then
        echo "  $label data: done"
      else
        echo "  $label data: to make by 'data' (${msg##*$'\n'})"
      fi
    done
    for n in s1 orc oc dense; do
      read -r stage data steps < <(plan_of "$n")
      waits=0; data_whole "$RUNS/$suite" "$data" > /dev/null 2>&1 || waits=1  # as data_finished judges it
      rc=0; msg=$($RECORD finished-on "$RUNS/$suite/$n" "$stage" "$data" "$steps" "$BATCH" "$WINDOW" 2>&1) || rc=$?
      case $rc in
        0) echo "  $n: trained" ;;
        10) echo "  $n: to train by 'train'$( ((waits)) && echo ' once the data is made')$(
              [[ -d $RUNS/$suite/$n/train_state_stage$stage ]] && echo ', resuming its saved state')" ;;
        *) echo "  $n: stops 'train': ${msg##*$'\n'}" ;;
      esac
    done
    for n in orc oc dense; do
      if [[ -f $RUNS/$suite/$n/model.safetensors ]]; then
        echo "  eval-$n: $(python3 pipelines/lib/eval_record.py "$RUNS/$suite/eval-$n" "$TRIALS")"
      else
        echo "  eval-$n: to evaluate once $n is trained ('eval' stops at it)"
      fi
    done
  done
}

# CPU hours of every step with a committed record, per suite (pipelines/lib/cost.py says from what).
cost() {
  # shellcheck disable=SC2086  # SUITES is a list of words
  python3 pipelines/lib/cost.py "$RUNS" $SUITES
}

case $WHAT in
  data) data ;;
  train) train ;;
  eval) evaluate ;;
  table) table ;;
  cost) cost ;;
  status) status ;;
  all) data; train; evaluate; table; cost ;;  # not &&: that would turn set -e off inside the steps
  *) echo "usage: $0 [data|train|eval|table|cost|status|all], got '$WHAT'" >&2; exit 2 ;;
esac
