# Shared by the pipelines (sourced, not run): what a checkpoint folder's training.json says.

# Has the last run of stage $2 in checkpoint $1 reached its planned steps?
finished() {
  python3 - "$1" "$2" <<'PY'
import json, sys
from pathlib import Path
path = Path(sys.argv[1]) / "training.json"
runs = json.loads(path.read_text()) if path.is_file() else []
runs = [r for r in (runs if isinstance(runs, list) else runs.get("runs", [])) if r.get("stage") == int(sys.argv[2])]
sys.exit(0 if runs and runs[-1].get("finished") else 1)
PY
}

# As `finished`, and a finished run must have read the data $3 (`slotvla train --data`): a checkpoint
# trained on other data (the clean demos alone, before the noisy ones were added) stops the pipeline
# with what to do, instead of being skipped into a table it does not belong to.
finished_on() {
  local rc=0
  python3 - "$1" "$2" "$3" <<'PY' || rc=$?
import json, sys
from pathlib import Path
path = Path(sys.argv[1]) / "training.json"
runs = json.loads(path.read_text()) if path.is_file() else []
runs = [r for r in (runs if isinstance(runs, list) else runs.get("runs", [])) if r.get("stage") == int(sys.argv[2])]
if not (runs and runs[-1].get("finished")):
    sys.exit(1)
if runs[-1].get("data") != sys.argv[3]:
    print(f"{sys.argv[1]} was trained on --data {runs[-1].get('data')}, this pipeline trains on --data "
          f"{sys.argv[3]}: move the checkpoint away (git mv) to train it again, or set NOISY_PER_TASK as it was",
          file=sys.stderr)
    sys.exit(3)
PY
  if (( rc == 3 )); then exit 3; fi
  return "$rc"
}

# The --data the last finished run of stage $2 in checkpoint $1 read (what a run built on it must read too).
trained_data() {
  python3 - "$1" "$2" <<'PY'
import json, sys
from pathlib import Path
path = Path(sys.argv[1]) / "training.json"
runs = json.loads(path.read_text())["runs"] if path.is_file() else []
done = [r for r in runs if r.get("stage") == int(sys.argv[2]) and r.get("finished")]
if not done:
    sys.exit(f"{sys.argv[1]}: no finished stage-{sys.argv[2]} run to take the training data from")
print(done[-1]["data"])
PY
}
