#!/usr/bin/env bash
# Does `pip install arfm` (no extras) go into an environment that already holds LeRobot without
# changing any package there, and does the LeRobot route work from it?
#
#     tools/check_install_beside_lerobot.sh [VENV]      (default: a new folder under /tmp)
#
# 1. a fresh venv with LeRobot first: lerobot[pi,smolvla,dataset]==0.6.1 at requirements.lock's
#    versions, as a LeRobot user has it;
# 2. `pip install` of this checkout into it, plain pip (no constraints, no extras);
# 3. `pip check`, and `pip freeze` before against after: any package changed is a failure;
#    metaworld and mujoco must not have come along;
# 4. the route: `arfm label/train/lerobot-plugin --help`, the plugin imports, `arfm collect`
#    refuses with the pip command of the bench extra, and two steps of a tiny arfm_pi0 through
#    lerobot-train with the plugin on a small synthetic dataset.
#
# Downloads what pip's cache lacks (torch and its CUDA libraries are several GB). Not part of
# `make test`. Exits non-zero at the first failed check.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
export HF_HUB_OFFLINE=1

PYTHON312=${PYTHON312:-}
if [ -z "$PYTHON312" ]; then  # as the Makefile looks for it
    for p in python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 \
        /usr/bin/python3.12; do
        if "$p" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
            PYTHON312=$p
            break
        fi
    done
fi
[ -n "$PYTHON312" ] || { echo "no Python 3.12 found: set PYTHON312=/path/to/python3.12" >&2; exit 1; }

VENV=${1:-$(mktemp -d /tmp/arfm-beside-lerobot.XXXXXX)}
PY=$VENV/bin/python
start=$SECONDS
say() { printf '\n[%4ds] %s\n' $((SECONDS - start)) "$*"; }

say "venv $VENV ($("$PYTHON312" --version))"
"$PYTHON312" -m venv "$VENV"
"$PY" -m pip install -qq --upgrade pip

say "1. LeRobot first: lerobot[pi,smolvla,dataset]==0.6.1 (requirements.lock's versions)"
"$PY" -m pip install -qq -c "$ROOT/requirements.lock" "lerobot[pi,smolvla,dataset]==0.6.1"
"$PY" -m pip freeze --all | sort >"$VENV/freeze-before.txt"
echo "$(wc -l <"$VENV/freeze-before.txt") packages"

say "2. pip install arfm (no extras) beside it"
"$PY" -m pip install -q "$ROOT"
"$PY" -m pip freeze --all | sort >"$VENV/freeze-after.txt"

say "3. nothing of LeRobot's environment changed"
"$PY" -m pip check
"$PY" - "$VENV/freeze-before.txt" "$VENV/freeze-after.txt" <<'EOF'
import sys

from packaging.version import Version


def read(path):
    out = {}
    for line in open(path):
        name, sep, version = line.strip().partition("==")
        if sep:
            out[name.lower()] = version
    return out


before, after = read(sys.argv[1]), read(sys.argv[2])
changed = {n: (v, after.get(n)) for n, v in before.items() if after.get(n) != v}
for name, (was, now) in sorted(changed.items()):
    how = "removed" if now is None else "downgraded" if Version(now) < Version(was) else "upgraded"
    print(f"  {how}: {name} {was} -> {now}")
added = sorted(set(after) - set(before))
print(f"  {len(before)} packages before, all unchanged: {not changed}; added: {', '.join(added)}")
for sim in ("metaworld", "mujoco"):
    if sim in after:
        print(f"  {sim} came along without the bench extra")
        changed[sim] = None
sys.exit(1 if changed else 0)
EOF

say "4. the LeRobot route from this environment"
"$VENV/bin/arfm" --version
"$VENV/bin/arfm" label --help >/dev/null && echo "arfm label --help: ok"
"$VENV/bin/arfm" train --help >/dev/null && echo "arfm train --help: ok"
"$VENV/bin/arfm" lerobot-plugin --help >/dev/null && echo "arfm lerobot-plugin --help: ok"
"$PY" -c "import arfm.policies.lerobot.plugin.modeling_arfm, arfm.policies.lerobot.plugin.processor_arfm, arfm.rewards.labeller, arfm.train.loop; print('plugin, labeller and loop import: ok')"
set +e
message=$("$VENV/bin/arfm" collect --suite tiny --out "$VENV/collect" 2>&1)
code=$?
set -e
echo "$message"
if [ "$code" -ne 2 ] || ! grep -q "pip install 'arfm\[bench\]'" <<<"$message"; then
    echo "arfm collect without the bench extra: expected exit 2 naming arfm[bench], got $code" >&2
    exit 1
fi

data=$VENV/data
(cd "$ROOT" && "$PY" -c "
import sys
from pathlib import Path
from tests.synthetic import make_metaworld_like, write_synthetic_labels
root = make_metaworld_like(Path(sys.argv[1]), episodes=4, length=12, image_size=32)
write_synthetic_labels(root)
" "$data" >"$VENV/dataset.log" 2>&1) || { tail -30 "$VENV/dataset.log"; exit 1; }
echo "a labelled synthetic dataset (4 episodes, 2 cameras) in $data"
"$VENV/bin/lerobot-train" \
    --policy.discover_packages_path=arfm.policies.lerobot.plugin --policy.type=arfm_pi0 \
    --policy.arfm.tiny=true --policy.arfm.labels="$data" --policy.chunk_size=8 \
    --policy.n_action_steps=8 --policy.max_action_dim=8 --policy.max_state_dim=8 \
    "--policy.image_resolution=[32, 32]" --policy.push_to_hub=false --policy.device=cpu \
    --dataset.repo_id=arfm/synthetic --dataset.root="$data" --batch_size=4 --steps=2 \
    --log_freq=1 --save_freq=2 --output_dir="$VENV/lerobot-train-run" --wandb.enable=false \
    --num_workers=0 >"$VENV/lerobot-train.log" 2>&1 || { tail -30 "$VENV/lerobot-train.log"; exit 1; }
grep -E "step:[0-9]+ " "$VENV/lerobot-train.log" | sed 's/^.*\(step:\)/  \1/'
test -f "$VENV/lerobot-train-run/checkpoints/000002/pretrained_model/config.json"
echo "lerobot-train with the plugin: 2 steps, checkpoint written"

say "all checks passed"
