# Shared by the pipelines (sourced, not run): what a checkpoint folder's training.json says
# (pipelines/lib/training_record.py reads it).

RECORD="python3 pipelines/lib/training_record.py"

# Has the last run of stage $2 in checkpoint $1 reached its planned steps, on the data $3 (`slotvla train
# --data`), and, where given, with the budget $4 steps of batch $5 x window $6? A checkpoint trained on
# other data (the clean demos alone, before the noisy ones were added) or with another budget stops the
# pipeline with what to do, instead of being skipped into a table it does not belong to.
finished_on() {
  local rc=0
  $RECORD finished-on "$@" || rc=$?
  case $rc in
    0) return 0 ;;
    10) return 1 ;;  # not finished: train it (a part-done run resumes)
    *) exit "$rc" ;;  # 3: trained on other data or with another budget; else the record could not be read
  esac
}

# The --data the last finished run of stage $2 in checkpoint $1 read (what a run built on it must read too).
trained_data() { $RECORD data "$1" "$2"; }

# "steps batch window lr rank match_objectness match_relevance" of stage $2's last finished run in
# checkpoint $1 (the stage-1 objective flags 0 where training.json predates them).
budget() { $RECORD budget "$1" "$2"; }

# The annotated folders of the main table's data, per suite: "name record label", the folder's name
# under DATA and the record `slotvla annotate --json` writes for it under RUNS/<suite>.
ANNOTATED_FOLDERS=("libero_plus annotate.json clean" "libero_plus_noise annotate_noise.json noisy")

# Does each folder of $2 (comma-separated, as `slotvla train --data` takes them) hold the annotation its
# record in suite folder $1 says (pipelines/lib/annotation_record.py)? The records are in git and the
# data is not, so a clone whose own annotation was cut short has a record and part of the frames. If
# not, prints the records not matched (space-separated) and returns 1.
data_whole() {
  local suite_runs=$1 folders folder entry name kept record missing=()
  IFS=, read -ra folders <<< "$2"
  for folder in "${folders[@]}"; do
    record=
    for entry in "${ANNOTATED_FOLDERS[@]}"; do
      read -r name kept _ <<< "$entry"
      if [[ ${folder##*/} == "$name" ]]; then record=$kept; fi
    done
    if [[ -z $record ]]; then missing+=("(none kept for $folder)"); continue; fi
    python3 pipelines/lib/annotation_record.py "$suite_runs/$record" "$folder" || missing+=("$suite_runs/$record")
  done
  (( ${#missing[@]} == 0 )) && return 0
  echo "${missing[*]}"
  return 1
}
