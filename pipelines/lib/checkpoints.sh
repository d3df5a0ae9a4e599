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
