#!/bin/sh
# Fuzzes the targets named as arguments side by side, each for $SECONDS_EACH seconds (default 600), at
# low priority; each target's log goes to runs/<target>.log. Run from fuzz/ after `cargo +nightly fuzz build`.
set -e
cd "$(dirname "$0")"
max_len() {
    case "$1" in
        frame | config) echo 8192 ;;
        image | detections) echo 4096 ;;
        weights | results) echo 16384 ;;
        nuscenes) echo 32768 ;;
        *) echo "unknown target $1" >&2; exit 2 ;;
    esac
}
for t in "$@"; do
    mkdir -p "runs/$t" "artifacts/$t"
    # -fork=1 with -ignore_*: a crash is saved to artifacts/<t>/ and the run goes on.
    nice -n 15 cargo +nightly fuzz run "$t" "runs/$t" "corpus/$t" -- \
        -max_total_time="${SECONDS_EACH:-600}" -rss_limit_mb=4096 -max_len="$(max_len "$t")" -timeout=10 \
        -fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1 -print_final_stats=1 \
        > "runs/$t.log" 2>&1 &
done
wait
