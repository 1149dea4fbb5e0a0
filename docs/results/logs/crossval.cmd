venibot crossval --data data/sim_cv_s0.npz --sup-budget 150 --budget 30 --out runs/crossval --report docs/results/crossval.md --threads 1 --no-progress
