#!/usr/bin/env bash
# Twenty-first round (session 24, 2026-12-20): no training, a weight average of round 18's three seeds.
# Written at 02:27, before any figure of a soup.
# Why: round 18's recipe run with seeds 0, 1 and 2 (round 18, round 20, replicate_v18_seed2)
# gives test figures spread over 0.878-0.898 DSC and 63-112 missed veins; all three start
# from round 17's student with lr <= 1e-4, so they lie in one basin, and a uniform average
# of their weights may keep what the recipe adds and damp what each draw added, at no
# inference cost (an output ensemble would cost a pass per member).
# Candidates, fixed now (soup.py):
#   soup3    the mean of the three exports' primary models (round 18 student, round 20 teacher,
#            seed 2 teacher), their teachers averaged beside them;
#   soup3end the mean of the three runs' iteration-2000 students (and teachers);
#   soup6    the mean of those six primary models.
# Choice rule, fixed now: round 19's (round19_choice.py: against round 18, aimed at the
# in-domain targets; val2 frame DSC must rise with no more failures + false positives).
# Read after the choice whatever it is: the six test sets, pymust test (seed 12), the
# seed-93 grids and contrast_size_sweep.py for round 18 and the three soups.
set -euo pipefail
cd /work/main
P=.venv/bin/python
L=docs/results/logs
R=runs/soup_v21
echo "start $(date -Is)"
mkdir -p $R
$P $L/checkpoint_weights.py runs/replicate_v18_seed2/mean_teacher/checkpoint.pt $R/seed2_end.safetensors
cp -n runs/shipped_v18/round18.safetensors $R/round18.safetensors
E0=runs/shipped_v18/end.safetensors
E1=runs/shipped_v20/end.safetensors
E2=$R/seed2_end.safetensors
X="runs/shipped_v18/round18.safetensors runs/shipped_v20/round20.safetensors runs/replicate_v18_seed2/seed2.safetensors"
$P $L/soup.py $R/soup3.safetensors $X
$P $L/soup.py $R/soup3end.safetensors $E0 $E1 $E2
$P $L/soup.py $R/soup6.safetensors $X $E0 $E1 $E2
echo "soups written $(date -Is)"
NAMES="soup3 soup3end soup6"
C="round18=$R/round18.safetensors"
for n in $NAMES; do C="$C $n=$R/$n.safetensors"; done
$P $L/multigrid_eval.py 41 20 $L/multigrid_val_s41_round21.json $C
$P $L/val2_choice.py $L/val2_choice_round21.json $C
$P $L/eval_frames_npz.py $L/pymust_frames_val_s13_s14.npz $L/pymust_val_s13_s14_round21.json $C
$P $L/eval_frames_npz.py $L/pymust_frames.npz $L/pymust_round21.json $C
$P $L/external_phantom_probe.py $L/external_phantom_round21.json $C
$P $L/round19_choice.py $L/multigrid_val_s41_round21.json $L/val2_choice_round21.json \
  $L/external_phantom_round21.json $L/pymust_round21.json $L/pymust_val_s13_s14_round21.json $L/round21_choice.json $NAMES
echo "choice made $(date -Is)"
$P $L/eval_frames_npz.py $L/pymust_frames_s12.npz $L/pymust_s12_round21.json $C
$P $L/multi_seed_test.py $L/multi_seed_test_round21.json $C -- data/sim_test_s22.npz data/sim_test_s24.npz data/sim_test_s25.npz data/sim_test_s26.npz data/sim_test_s27.npz data/sim_test_s28.npz
$P $L/multigrid_eval.py 93 20 $L/multigrid_test_s93_round21.json $C
$P $L/contrast_size_sweep.py $L/contrast_size_sweep_round21.json $C
echo "done $(date -Is)"
