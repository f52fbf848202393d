#!/usr/bin/env bash
# Issue 15: seeds 10-13 for every row of the paper comparison. Added after the 10-seed results
# were read, because Holm over the family's 70 tests cannot go below 0.137 with 10 pairs (14
# allow 0.009); reported as such, beside the 10-seed analysis, which stays the primary one.
# Resumable: rerun after a stop; finished (variant, seed) runs are reused.
set -uo pipefail
# Run from the repository root (where .venv and runs/ are).
Q=".venv/bin/qnm-hw compare --preset paper --jobs 2 --out runs/paper-compare"
ALL=mappo,mappo-lag,maddpg,prior,random,hybrid,vdn-snn,qmix,qmix-lag
nice -n 10 $Q --seeds 14 --algos $ALL || exit 1
mkdir -p runs/paper-14 && cp -r runs/paper-compare/compare.{json,md,png} runs/paper-compare/tables runs/paper-14/
.venv/bin/python -m bench.paper_claims runs/paper-compare --out runs/paper-14 || exit 1
# The 10-seed analysis again in runs/paper-compare (every run reused).
nice -n 10 $Q --seeds 10 --algos $ALL
echo seeds14 done
