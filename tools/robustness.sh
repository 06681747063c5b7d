#!/usr/bin/env bash
# The paper's robustness protocol (Table 4) on a folder of synthetic frames: runs `bevdilation detect --frames`
# clean and under each corruption (depth one-hot noise, depth random noise, spatial misalignment), scores each
# with `bevdilation eval --frames`, and prints a markdown table of mAP, NDS and mATE with the drop against clean.
#
#   tools/robustness.sh WEIGHTS FRAMES_DIR [OUT_DIR]
#
# Environment: CONFIG (default configs/bevdilation-tiny.json), BIN (default target/release/bevdilation, built
# if missing), SEED (--corruption-seed, default 0), and extra detect options for every run in DETECT_ARGS
# (e.g. "--prefix weights/"). Each run's detections and metrics_summary.json stay in OUT_DIR/<run>/
# (default: a temporary folder, printed). The corruptions are those of src/model/corruption.rs at the
# protocol's defaults (docs/robustness.md); change them in RUNS below.
set -euo pipefail

if [ $# -lt 2 ] || [ $# -gt 3 ]; then
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
weights=$1
frames=$2
out=${3:-$(mktemp -d -t bevdilation-robustness.XXXXXX)}
config=${CONFIG:-configs/bevdilation-tiny.json}
bin=${BIN:-target/release/bevdilation}
seed=${SEED:-0}
# shellcheck disable=SC2206 # word splitting wanted
extra=(${DETECT_ARGS:-})

if [ ! -x "$bin" ]; then
    cargo build --release --quiet
fi
[ -f "$weights" ] || { echo "error: no weights file $weights" >&2; exit 2; }
[ -d "$frames" ] || { echo "error: no frames folder $frames" >&2; exit 2; }
mkdir -p "$out"

# name|label|detect options
RUNS=(
    "clean|Baseline|"
    "depth-one-hot|One-hot Noise|--depth-noise one-hot"
    "depth-random|Random Noise|--depth-noise random"
    "misalign|Spatial Misalignment|--misalign 5"
)

# A number from a metrics_summary.json: the first line with the key (mean_ap, nd_score: top level only).
value() { grep -m1 "\"$2\":" "$1" | sed -e 's/.*: *//' -e 's/,$//'; }

declare -A map nds ate
for run in "${RUNS[@]}"; do
    IFS='|' read -r name label opts <<<"$run"
    dir=$out/$name
    # shellcheck disable=SC2086 # the options are words
    "$bin" detect --config "$config" --weights "$weights" "${extra[@]}" --frames "$frames" --out-dir "$dir" \
        --corruption-seed "$seed" $opts 2>"$out/$name.log" || { cat "$out/$name.log" >&2; exit 1; }
    "$bin" eval --frames "$frames" --detections "$dir" --out "$dir/metrics" >"$out/$name.eval.txt"
    summary=$dir/metrics/metrics_summary.json
    map[$name]=$(value "$summary" mean_ap)
    nds[$name]=$(value "$summary" nd_score)
    ate[$name]=$(grep -A1 '"tp_errors"' "$summary" | sed -n 2p | sed -e 's/.*: *//' -e 's/,$//')
    echo "$label: mAP ${map[$name]}, NDS ${nds[$name]} ($dir)" >&2
done

n=$(find "$frames" -mindepth 2 -maxdepth 2 -name gt.json | wc -l)
echo
echo "Robustness on $n synthetic frames of $frames (weights $weights, config $config, corruption seed $seed):"
echo
echo "| Degradation | mAP (%) | NDS (%) | mATE (m) |"
echo "|---|---|---|---|"
for run in "${RUNS[@]}"; do
    IFS='|' read -r name label _ <<<"$run"
    awk -v l="$label" -v m="${map[$name]}" -v n="${nds[$name]}" -v a="${ate[$name]}" \
        -v m0="${map[clean]}" -v n0="${nds[clean]}" -v a0="${ate[clean]}" -v base="$name" 'BEGIN {
        if (base == "clean") { printf "| %s | %.1f | %.1f | %.3f |\n", l, 100*m, 100*n, a }
        else { printf "| %s | %.1f (%+.1f) | %.1f (%+.1f) | %.3f (%+.3f) |\n", l, 100*m, 100*(m-m0), 100*n, 100*(n-n0), a, a-a0 }
    }'
done
echo
echo "(change against the baseline in parentheses; runs in $out)"
