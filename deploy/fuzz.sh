#!/usr/bin/env bash
# Fuzzes every decoder that reads untrusted bytes: the targets of fuzz/ (camera, environment and
# rendered frame headers, client and server JSON messages, JPEG, image files, Radiance .hdr, the
# scene file), built as libFuzzer binaries by cargo fuzz on stable Rust (--sanitizer none).
#
#   deploy/fuzz.sh DURATION [TARGET...]
#
# DURATION is the wall time of the whole run, in seconds or with s, m or h (90s, 30m, 8h),
# shared by the targets (all of them, or those named), as many at once as there are cores
# ($MRDOME_FUZZ_JOBS to choose). Each target starts from its corpus (fuzz/corpus/TARGET), its
# seeds as made now, and its regression inputs (fuzz/regressions/TARGET), and grows its own in
# $MRDOME_FUZZ_WORK/TARGET (default target/fuzz-work), kept from run to run. An input that
# makes a target panic, hang (past $MRDOME_FUZZ_TIMEOUT seconds, default 30) or run out of
# memory is saved in fuzz/artifacts/TARGET/; once the decoder is fixed it goes into
# fuzz/regressions/TARGET/, which `cargo test` replays. Exits non-zero when any target failed.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { sed -n '6,15p' "$0" >&2; exit 2; }
[ $# -ge 1 ] || usage
number=${1%[smh]}
case "$number" in
  ''|*[!0-9]*) usage ;;
esac
case "$1" in
  *h) total=$(( number * 3600 )) ;;
  *m) total=$(( number * 60 )) ;;
  *) total=$number ;;
esac
shift

bash deploy/install-deps.sh --fuzz

harness=fuzz/libfuzzer
target_dir="${CARGO_TARGET_DIR:-target}/libfuzzer"
echo "== building the fuzz targets ($harness)"
cargo fuzz build --fuzz-dir "$harness" --sanitizer none --debug-assertions --target-dir "$target_dir"
bin_dir="$target_dir/$(rustc -vV | sed -n 's/^host: //p')/release"

if [ $# -gt 0 ]; then
  targets=("$@")
else
  mapfile -t targets < <(cargo fuzz list --fuzz-dir "$harness")
fi
jobs="${MRDOME_FUZZ_JOBS:-$(nproc)}"
[ "$jobs" -le "${#targets[@]}" ] || jobs=${#targets[@]}
rounds=$(( (${#targets[@]} + jobs - 1) / jobs ))
each=$(( total / rounds ))
[ "$each" -ge 1 ] || each=1
work="${MRDOME_FUZZ_WORK:-target/fuzz-work}"
logs="$work/logs"
mkdir -p "$logs"
# The seeds as the encoders make them now, beside the checked-in corpus.
cargo run --release --locked --quiet -p mrdome-fuzz -- "$work/seeds" > /dev/null
echo "== fuzzing ${#targets[@]} targets, $jobs at a time, ${each}s each"

# One target: its scratch corpus first (libFuzzer adds what it finds there), then the
# checked-in inputs, read only.
fuzz_one() {
  local name=$1
  mkdir -p "$work/$name" "fuzz/artifacts/$name"
  local inputs=("$work/$name" "fuzz/corpus/$name" "$work/seeds/$name")
  [ -d "fuzz/regressions/$name" ] && inputs+=("fuzz/regressions/$name")
  if "$bin_dir/$name" -max_total_time="$each" -timeout="${MRDOME_FUZZ_TIMEOUT:-30}" \
      -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="fuzz/artifacts/$name/" \
      "${inputs[@]}" > "$logs/$name.log" 2>&1; then
    echo "$name: $(grep -E '^stat::number_of_executed_units' "$logs/$name.log" | awk '{print $2}') runs, no failure"
  else
    echo "$name: FAILED, input saved in fuzz/artifacts/$name/; the end of $logs/$name.log:"
    tail -n 30 "$logs/$name.log"
    # The panic itself (above the backtrace) and the input, so that a failure on a machine
    # whose files are gone can be replayed from its log alone.
    grep -m 1 -A 2 'panicked at' "$logs/$name.log" || true
    local unit
    unit=$(sed -n 's/.*Test unit written to //p' "$logs/$name.log" | tail -n 1)
    if [ -n "$unit" ] && [ -f "$unit" ] && [ "$(stat -c %s "$unit")" -le 65536 ]; then
      echo "$name: the input, base64 (base64 -d > FILE to replay it):"
      base64 -w 0 "$unit"
      echo
    fi
    return 1
  fi
}

failed=0
pids=()
for name in "${targets[@]}"; do
  fuzz_one "$name" &
  pids+=($!)
  if [ ${#pids[@]} -ge "$jobs" ]; then
    wait "${pids[0]}" || failed=1
    pids=("${pids[@]:1}")
  fi
done
for pid in "${pids[@]}"; do
  wait "$pid" || failed=1
done
exit "$failed"
