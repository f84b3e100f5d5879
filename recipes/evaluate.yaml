# Held-out metrics of F, G and F o G against baselines: `hmpc evaluate` (hmpc/eval/metrics.py).
# --estimator, --predictor, --dataset, --out and --split set the keys of the same names;
# --set KEY=VALUE any key. The held-out trials are those of each checkpoint's own recipe.
estimator: null                # F checkpoint (null: G alone)
predictor: null                # G checkpoint (null: F alone); F o G needs both
dataset: null                  # the collection dir the checkpoints were trained on, or a list
out: outputs/metrics           # metrics.json, report.md, plots/
split: test                    # test: the held-out report; val: compare candidate models
