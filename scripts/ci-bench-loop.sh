#!/usr/bin/env bash
# CI: short runs of the loop-jitter benchmarks; prints their tables (issue 5, item 8).
#   servo-rt bench loop    bare C loop vs the C servo thread (idle, beside a GIL hog) vs cyclictest
#   servo-rt bench daemon  the real daemon while a client streams waypoints and polls
#                          status, GIL hog off and on, beside the bare loop and cyclictest
#                          (root: private netns), computing ahead and (path 'deadline')
#                          not; the same for the 6-joint arm (--robot)
#   servo-rt soak          random moves, requests and injected faults, checked after each
#                          (SERVO_RT_CI_SOAK_S, default 600 s; report out/soak/soak.json;
#                          root: private netns); a failed check makes the status non-zero
# Seconds: SERVO_RT_CI_BENCH_S (default 5 per scenario / of streaming). JSON and PNG go to
# out/bench/ (BENCH_RESULTS). The figures are reported, never asserted: the exit status is
# non-zero only if a benchmark could not run at all.
set -uo pipefail
cd "$(dirname "$0")/.."
S=${SERVO_RT_CI_BENCH_S:-5}
OUT=${BENCH_RESULTS:-out/bench}
mkdir -p "$OUT"
PY=.venv/bin/python
rc=0
echo "== servo-rt bench loop (${S} s per scenario) =="
$PY -m servo_rt.cli.main bench loop --duration "$S" -q --json "$OUT/loop-jitter.json" \
    --plot "$OUT/loop-jitter.png" || rc=1
echo
echo "== servo-rt bench daemon (${S} s streaming) =="
if [ "$(id -u)" = 0 ]; then
    $PY -m servo_rt.cli.main bench daemon --duration "$S" --idle 2 -q --path socket,sleep,deadline \
        --json "$OUT/daemon-jitter.json" --plot "$OUT/daemon-jitter.png" || rc=1
    echo
    echo "== servo-rt bench daemon --robot (6 axes on 3 buses at 1 ms, ${S} s streaming) =="
    $PY -m servo_rt.cli.main bench daemon --robot --gil-hog on --duration "$S" --idle 2 -q \
        --json "$OUT/daemon-jitter-robot.json" || rc=1
else
    echo "skipped: needs root for a private network namespace (udp_multicast)"
fi
echo
# issue 13: the soak, 10 minutes (1.2 million cycles at 2 kHz); its checks decide the status
SOAK_S=${SERVO_RT_CI_SOAK_S:-600}
echo "== servo-rt soak (${SOAK_S} s: random moves, requests and faults) =="
if [ "$(id -u)" = 0 ]; then
    $PY -m servo_rt.cli.main soak --duration "$SOAK_S" --out "${SERVO_RT_CI_SOAK_OUT:-out/soak}" \
        --progress 30 || rc=1
else
    echo "skipped: needs root for a private network namespace (udp_multicast)"
fi
exit $rc
