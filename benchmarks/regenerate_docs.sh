#!/usr/bin/env bash
# Regenerates every bundle-dependent table and figure of the README and docs/ after a model change.
#
# Usage (repository root, with the train, eval and test extras installed):
#   bash benchmarks/regenerate_docs.sh REAL_MINI_JSON CHECKPOINT [PREVIOUS_BUNDLE]
# REAL_MINI_JSON: real photos in Omni3D format; CHECKPOINT: the default bundle's training checkpoint (last.pt),
# for the torch column of the benchmark, or - when it is not at hand (the torch side then times the manifest's
# model_config with random head weights: the same computation, the same latency); PREVIOUS_BUNDLE: the bundle it
# replaces, benchmarked against it in alternating pairs (three each, runs/regen/pair_*.txt). Needs the test
# splits of the README's results section in data/outdoor, data/synth and data/mixedtest, and the validation split
# data/mixed5 (docs/TRAINING.md) that the confidence figure's fit reads. Accuracy runs go two
# at a time (one per core); the timed ones (benchmark, memory, slider speed, input policy) run alone afterwards.
# TIMED=0 skips the timed runs, for a change that leaves the graphs and the runtime's speed as they were (a
# confidence refit with `catfree3d fit-confidence`); ACCURACY=0 skips the accuracy runs instead, for a change that
# leaves every prediction byte for byte as it was (`catfree3d upgrade-bundle`: tests/test_default_bundle_pin.py
# still passes) and only the speed moves.
# The prose around the tables quotes their numbers: update it from the regenerated files.
set -euo pipefail
REAL=${1:?usage: regenerate_docs.sh REAL_MINI_JSON CHECKPOINT}
CKPT=${2:?usage: regenerate_docs.sh REAL_MINI_JSON CHECKPOINT}
OLD=${3:-}
B=sdk/models/default
mkdir -p runs/regen

lane_a() {
  python benchmarks/release_results.py --bundle "$B" --outdoor data/outdoor/test.json --indoor data/synth/test.json \
    --mixed data/mixedtest/test.json --real "$REAL" --seeds 3 --threads 1 --out docs/results
}

lane_b() {
  for pair in outdoor:outdoor synth:synth mixedtest:mixed; do
    python benchmarks/hypotheses.py --data "data/${pair%%:*}/test.json" --bundle "$B" \
      --out "docs/hypotheses/default/${pair##*:}/s1"
  done
  python benchmarks/scale_check.py --data data/outdoor/test.json > runs/regen/scale_check.txt
  rm -rf runs/paper_suite
  catfree3d eval --suite paper --data data/synth/test.json --bundle "$B" --seeds 3 --ablation-seeds 2 \
    --out runs/paper_suite --threads 1
  rm -rf docs/paper_suite && cp -r runs/paper_suite docs/paper_suite
  for split in synth outdoor; do
    catfree3d eval --data "data/$split/test.json" --bundle "$B" --variant int8 --seeds 3 --threads 1 \
      --out "runs/regen/int8_$split" > "runs/regen/int8_$split.txt"
  done
  catfree3d predict examples/scene.jpg --boxes examples/boxes.json --K examples/K.json \
    --viz docs/figures/example_viz.png --out runs/regen/example.json
  python benchmarks/annotate_session.py --images 5 --seed 3000 --out runs/regen/annotate_session.json
  python benchmarks/annotate_screenshot.py
  python benchmarks/confidence_terms.py --fit data/mixed5/val.json --test data/mixedtest/test.json \
    --test data/outdoor/test.json --test data/synth/test.json --plot docs/figures/confidence_threshold.png \
    --threads 1 > runs/regen/confidence_terms.md
}

if [ "${ACCURACY:-1}" != 0 ]; then
  lane_a > runs/regen/lane_a.log 2>&1 &
  a=$!
  lane_b > runs/regen/lane_b.log 2>&1 || { echo "lane b failed: runs/regen/lane_b.log" >&2; exit 1; }
  wait "$a" || { echo "lane a failed: runs/regen/lane_a.log" >&2; exit 1; }
fi
if [ "${TIMED:-1}" = 0 ]; then
  echo "done (timed runs skipped): runs/regen holds the printed numbers"
  exit 0
fi

ckpt_args=()
[ "$CKPT" = - ] || ckpt_args=(--ckpt "$CKPT")
catfree3d bench --compare-torch "${ckpt_args[@]}" --json --out docs/bench
python benchmarks/deploy_numbers.py --threads 2 --repeats 30 > runs/regen/deploy_numbers.md
python benchmarks/annotate_speed.py > runs/regen/annotate_speed.json
python benchmarks/input_policy.py --data data/outdoor/test.json --limit 150 --threads 2 --repeats 10 \
  --out docs/input_policy
if [ -n "$OLD" ]; then
  for i in 1 2 3; do
    for pair in "old:$OLD" "new:$B"; do
      catfree3d bench --bundle "${pair#*:}" --objects 5 --steps 1 --threads 2 --repeats 40 --no-scaling \
        > "runs/regen/pair_${pair%%:*}_$i.txt"
    done
  done
fi
echo "done: runs/regen holds the printed numbers"
