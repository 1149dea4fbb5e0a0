set -e
cd /work/main
for s in 22 24 25 26 27 28; do
  .venv/bin/python docs/results/logs/errors_by_lumen_height.py resources/models/venibot_semi_resnext_unet.safetensors data/sim_test_s$s.npz $s /tmp/h18_s$s.json
done
