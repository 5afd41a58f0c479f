#!/usr/bin/env bash
# Soaks the server: `mrdome serve` (release build) on a port of its own, under `mrdome load`
# with churn, for a given time, then a verdict on whether it could run all day unattended.
#
#   deploy/soak.sh [DURATION] [LOAD OPTION...]
#
# DURATION is the wall time of the load, in seconds or with s, m or h (90s, 30m, 8h; default
# 1h), whole minutes, at least one more than the warm-up. The load is $MRDOME_SOAK_CLIENTS users
# (default 4) streaming $MRDOME_SOAK_SIZE frames (320x240) at $MRDOME_SOAK_FPS (12) to the demo
# scene, one of them replaced by a newcomer every $MRDOME_SOAK_REPLACE_S seconds (15; 0 for
# none); options after DURATION go to `mrdome load` (`--quality 60`, `--token T`). Each minute
# it prints the server's resident memory (the median of a sample every 5 s), its GPU memory
# (nvidia-smi's figure for its process, else n/a), the frames it sent a second, the p99 of a
# frame's time in the server (interpolated in the `mrdome_stage_seconds{stage="total"}`
# histogram over that minute, as Prometheus's histogram_quantile does) and its error count
# (`frame_errors_total`). The first $MRDOME_SOAK_WARMUP_MIN minutes (default 1) are warm-up.
# The verdict: memory flat after the warm-up (the last minute's resident memory less than 5 %
# above the first minute's after it), no error (`frame_errors_total` and
# `connections_refused_total` unchanged, the load without a protocol error), fps held (the last
# minute's no more than 10 % below the first's after the warm-up). Exits non-zero on a failed
# verdict. The logs are kept in $MRDOME_SOAK_DIR (default a new temporary directory), named at
# the end.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { sed -n '5,22p' "$0" >&2; exit 2; }
duration=${1:-1h}
if [ $# -ge 1 ]; then shift; fi
number=${duration%[smh]}
case "$number" in
  ''|*[!0-9]*) usage ;;
esac
case "$duration" in
  *h) total=$(( number * 3600 )) ;;
  *m) total=$(( number * 60 )) ;;
  *) total=$number ;;
esac
clients=${MRDOME_SOAK_CLIENTS:-4}
size=${MRDOME_SOAK_SIZE:-320x240}
fps=${MRDOME_SOAK_FPS:-12}
replace=${MRDOME_SOAK_REPLACE_S:-15}
warmup=${MRDOME_SOAK_WARMUP_MIN:-1}
minutes=$(( total / 60 ))
if [ $(( total % 60 )) -ne 0 ] || [ "$minutes" -le "$warmup" ]; then
  echo "soak: DURATION must be whole minutes, more than the warm-up's $warmup" >&2
  usage
fi

export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
fi
echo "== building mrdome (release)"
cargo build --release --locked --quiet -p mrdome
mrdome="${CARGO_TARGET_DIR:-target}/release/mrdome"

dir=${MRDOME_SOAK_DIR:-$(mktemp -d -t mrdome-soak.XXXXXX)}
mkdir -p "$dir"
server_pid="" load_pid=""
cleanup() {
  [ -n "$load_pid" ] && kill "$load_pid" 2>/dev/null || true
  [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null && wait "$server_pid" 2>/dev/null || true
}
trap cleanup EXIT

NO_COLOR=1 RUST_LOG="${RUST_LOG:-info,wgpu_hal=warn,wgpu_core=warn,naga=warn}" \
  "$mrdome" serve --listen 127.0.0.1:0 --data "$dir/data" --scene scenes/demo-dome.json \
  > "$dir/server.log" 2>&1 &
server_pid=$!

# An HTTP GET of $1 from the server, with bash's own sockets (no curl to install): the whole
# response (`http`), or its body (`get`).
http() {
  local fd
  exec {fd}<>"/dev/tcp/${addr%:*}/${addr##*:}" || return 1
  printf 'GET %s HTTP/1.0\r\nHost: %s\r\n\r\n' "$1" "$addr" >&"$fd"
  cat <&"$fd"
  exec {fd}<&-
}
get() { http "$1" | sed '1,/^\r$/d'; }
ready() { http /readyz 2>/dev/null | head -n 1 | grep -q ' 200 '; }

addr=""
for _ in $(seq 600); do
  kill -0 "$server_pid" 2>/dev/null || { echo "soak: the server exited:"; tail -n 20 "$dir/server.log"; exit 1; }
  [ -n "$addr" ] || addr=$(sed -n 's/.*serving.*addr=\([0-9.]*:[0-9]*\).*/\1/p' "$dir/server.log" | head -n 1)
  [ -n "$addr" ] && ready && break
  sleep 0.1
done
[ -n "$addr" ] && ready || { echo "soak: the server is not ready:"; tail -n 20 "$dir/server.log"; exit 1; }

# The load as a script: $clients at once, one replaced every $replace seconds, the one that has
# stayed longest leaving as a newcomer joins; the load ends a few seconds past $total, so that
# the last minute measured is all under load. Each client takes the palette's colours in turn,
# and those present at once are fewer than the palette's six.
end=$(( total + 5 ))
{
  echo '{ "session": "demo", "clients": ['
  n=0 joins=() leaves=()
  for (( i = 0; i < clients; i++ )); do joins+=(0); leaves+=("$end"); done
  if [ "$replace" -gt 0 ]; then
    for (( at = replace; at < total; at += replace )); do
      leaves[n]=$at; n=$(( n + 1 ))
      joins+=("$at"); leaves+=("$end")
    done
  fi
  for i in "${!joins[@]}"; do
    [ "$i" -gt 0 ] && echo ','
    printf '{ "name": "user-%d", "join_s": %d, "leave_s": %d, "fps": %s, "size": "%s", "seed": %d }' \
      "$i" "${joins[i]}" "${leaves[i]}" "$fps" "$size" "$i"
  done
  echo '] }'
} > "$dir/load-script.json"
users=$(grep -c '"name"' "$dir/load-script.json")

# The sum over every label of counter $1 in metrics file $2; `delta` its rise from file $2 to $3.
counter() {
  awk -v name="$1" '$1 == name || index($1, name "{") == 1 { s += $NF } END { printf "%d", s }' "$2"
}
delta() { echo $(( $(counter "$1" "$3") - $(counter "$1" "$2") )); }
# The p99 of a frame's total time in ms, from the stage="total" buckets of metrics file $2 less
# those of $1: the bucket where the 99th percentile falls, interpolated linearly within it.
p99_ms() {
  awk '
    /^mrdome_stage_seconds_bucket\{/ && /stage="total"/ {
      match($0, /le="[^"]*"/); le = substr($0, RSTART + 4, RLENGTH - 5)
      if (FILENAME == ARGV[1]) before[le] = $NF; else { after[le] = $NF; order[++n] = le }
    }
    END {
      total = after["+Inf"] - before["+Inf"]
      if (total <= 0) { print "n/a"; exit }
      rank = 0.99 * total; lower = 0; below = 0
      for (i = 1; i <= n; i++) {
        le = order[i]; count = after[le] - before[le]
        if (le == "+Inf") { printf ">%.0f", lower * 1000; exit }
        if (count >= rank) {
          printf "%.1f", (lower + (le - lower) * (rank - below) / (count - below)) * 1000; exit
        }
        lower = le; below = count
      }
    }' "$1" "$2"
}
rss_kib() { awk '/^VmRSS:/ { print $2 }' "/proc/$server_pid/status"; }
gpu_mib() {
  if command -v nvidia-smi > /dev/null; then
    nvidia-smi --query-compute-apps=pid,used_memory --format=csv,noheader,nounits 2>/dev/null |
      awk -F', *' -v pid="$server_pid" '$1 == pid { print $2; found = 1 }
        END { if (!found) print "n/a" }'
  else
    echo "n/a"
  fi
}
median() { sort -n | awk '{ v[NR] = $1 } END { print v[int(NR / 2) + 1] }'; }

zero="$dir/metrics-0.txt"
get /metrics > "$zero"
echo "== soak: $users users over ${total}s, $clients at once (one replaced every ${replace}s)," \
  "$size at $fps fps, against $addr (pid $server_pid); logs in $dir"
"$mrdome" load --url "ws://$addr/ws" --script "$dir/load-script.json" "$@" \
  > "$dir/load.txt" 2> "$dir/load.log" &
load_pid=$!
start=$SECONDS

died() { echo "soak: the server died:"; tail -n 20 "$dir/server.log"; exit 1; }
printf '%6s %10s %10s %8s %9s %7s\n' minute "rss MiB" "gpu MiB" fps "p99 ms" errors
rss=() rate=()
for (( minute = 1; minute <= minutes; minute++ )); do
  samples=()
  while [ $(( SECONDS - start )) -lt $(( minute * 60 )) ]; do
    kill -0 "$server_pid" 2>/dev/null || died
    samples+=("$(rss_kib)")
    sleep 5
  done
  previous="$dir/metrics-$(( minute - 1 )).txt" current="$dir/metrics-$minute.txt"
  get /metrics > "$current"
  rss[minute]=$(printf '%s\n' "${samples[@]}" | median)
  rate[minute]=$(awk -v s="$(delta mrdome_frames_sent_total "$previous" "$current")" \
    'BEGIN { printf "%.2f", s / 60 }')
  printf '%6d %10.1f %10s %8s %9s %7d%s\n' "$minute" \
    "$(awk -v k="${rss[minute]}" 'BEGIN { print k / 1024 }')" "$(gpu_mib)" "${rate[minute]}" \
    "$(p99_ms "$previous" "$current")" "$(delta mrdome_frame_errors_total "$zero" "$current")" \
    "$([ "$minute" -le "$warmup" ] && echo "  (warm-up)")"
done

load_status=0
wait "$load_pid" || load_status=$?
load_pid=""
end="$dir/metrics-end.txt"
get /metrics > "$end"
echo "== the load's own report (latency: the clients' round trip; fps: each client's over its" \
  "stay, summed)"
grep -E '^(client|total|error:) ' "$dir/load.txt" | head -n 8 || true
echo "== verdict"

failed=0
verdict() { # $1: 1 passed, 0 failed; the rest: what
  local passed=$1
  shift
  if [ "$passed" -eq 1 ]; then echo "PASS $*"; else echo "FAIL $*"; failed=1; fi
}
first=$(( warmup + 1 ))
growth=$(awk -v a="${rss[first]}" -v b="${rss[minutes]}" 'BEGIN { printf "%.2f", (b / a - 1) * 100 }')
verdict "$(awk -v g="$growth" 'BEGIN { print (g < 5) ? 1 : 0 }')" \
  "memory flat: $(( rss[first] / 1024 )) MiB in minute $first, $(( rss[minutes] / 1024 )) MiB in" \
  "minute $minutes ($growth %, under 5 %)"
frame_errors=$(delta mrdome_frame_errors_total "$zero" "$end")
refused=$(delta mrdome_connections_refused_total "$zero" "$end")
clean=$([ "$frame_errors" -eq 0 ] && [ "$refused" -eq 0 ] && [ "$load_status" -eq 0 ] && echo 1 || echo 0)
verdict "$clean" "no error: frame_errors_total +$frame_errors, connections_refused_total" \
  "+$refused, load exit $load_status"
verdict "$(awk -v a="${rate[first]}" -v b="${rate[minutes]}" 'BEGIN { print (a > 0 && b >= 0.9 * a) ? 1 : 0 }')" \
  "fps held: ${rate[first]} in minute $first, ${rate[minutes]} in minute $minutes (at least 90 %)"
echo "logs: $dir"
exit "$failed"
