#!/usr/bin/env bash
# The screening protocol of docs/pusht/ablation.md: train a variant on the Push-T data set with
# a short schedule (8 epochs of 2048 windows by default), evaluate it, and print one line per
# score with the per-mode AUROC and the weighted total at alpha 0.15.
#
#   scripts/pusht_screen.sh NAME [wmwatch train flags...]
#
# DATA (out/pusht), CACHE (out/pusht-cache) and SCREEN (out/screen) can be set in the
# environment; EPOCHS and SAMPLES change the schedule. Needs target/release/wmwatch.
set -euo pipefail
cd "$(dirname "$0")/.."
name=$1; shift
W=${W:-target/release/wmwatch}
DATA=${DATA:-out/pusht}
CACHE=${CACHE:-out/pusht-cache}
SCREEN=${SCREEN:-out/screen}
EPOCHS=${EPOCHS:-8}
SAMPLES=${SAMPLES:-2048}
mkdir -p "$SCREEN"
model="$SCREEN/$name"
start=$(date +%s)
# EVAL_ONLY=1: evaluate the model trained before (e.g. with other eval flags, in EVAL_FLAGS).
if [ -z "${EVAL_ONLY:-}" ]; then
  rm -rf "$model" "$model-report"
  "$W" train "$DATA" --cache "$CACHE" --out "$model" --epochs "$EPOCHS" --samples-per-epoch "$SAMPLES" \
    --val-samples 512 --lr 2e-3 --double-every 100 --max-horizon 1 "$@" > "$model.train.log" 2>&1
fi
mid=$(date +%s)
rm -rf "$model-report"
"$W" eval "$DATA" --model "$model" --cache "$CACHE" --alpha 0.15 --folds 32 --out "$model-report" ${EVAL_FLAGS:-} > "$model.eval.log" 2>&1
end=$(date +%s)
python3 - "$model-report/report.json" "$name" "$((mid - start))" "$((end - mid))" "$model" "$*" <<'PY'
import json, sys, glob, os
r = json.load(open(sys.argv[1]))
name, tt, et, model, flags = sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5], sys.argv[6]
cards = sorted(glob.glob(os.path.join(model, "member-*", "model.json"))) or [os.path.join(model, "model.json")]
vals = [json.load(open(c)) for c in cards]
vz = sum(c["epochs"][c["best_epoch"]]["val"]["latent"] for c in vals) / len(vals)
vl = sum(c["best_val_loss"] for c in vals) / len(vals)
modes = sorted(r["n_failure"])
print(f"## {name}  (flags: {flags or '-'}; train {tt} s, eval {et} s; val loss {vl:.4f}, val latent MSE {vz:.4f}; filter start {r.get('filter_start', 'renormalised')})")
print("| score | " + " | ".join(modes) + " | nominal | failure | weighted |")
print("|---|" + "---:|" * (len(modes) + 3))
for m in r["methods"]:
    au = " | ".join(f"{m['auroc'][k]:.3f}" for k in modes)
    f = lambda x: f"{100*x['mean']:.1f} ± {100*x['std']:.1f}"
    print(f"| {m['score']} | {au} | {f(m['nominal'])} | {f(m['failure'])} | {f(m['weighted'])} |")
PY
