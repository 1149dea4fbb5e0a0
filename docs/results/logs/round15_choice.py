"""Apply the round-15 choice rule (shipped_train_v15.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round15_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json OUT.json

Round 13's rule (``round13_choice.py``) with round 15 as the candidate; PYMUST_VAL is the 56
frames of seeds 13 and 14 (``pymust_frames_val_s13_s14.npz``).
"""

import sys

import round13_choice

if __name__ == "__main__":
    round13_choice.main(*sys.argv[1:7], new="round15")
