#!/usr/bin/env bash
# Reproduces docs/measurements.md, issue 16, "The daemon, 20 s against sim-robot with reference
# frames":
#   vservo demo --duration 20 --out D   (teach/ + reference.csv + link.key)
#   the shipped config/vservo.toml with reference.file / reference.frames pointing into D
#   sim-robot (defaults = demo's sim: texture seed 7, 256 px, f 300, 125 ms, 30 ms latency)
#   vservo run --config ..., vservo ctl start, SIGTERM 21 s later, the exit summary (JSON).
#
# Usage: daemon20.sh [VSERVO_BIN] [SIM_ROBOT_BIN]
#   VSERVO_BIN     default <repo>/target/release/vservo (cargo build --release -p vservo)
#   SIM_ROBOT_BIN  default $SIM_ROBOT or <repo>/target/release/sim-robot
#                  (cargo build --release -p sim-robot)
# Environment:
#   TEACH_DIR=DIR  reuse the output of an earlier `vservo demo --duration 20 --out DIR`
#                  (skips the demo: same reference for two builds, and ~1 min less)
#   KEEP=1         keep the temp dir (logs, config, telemetry off) instead of deleting it
#   RUN_S=21       seconds between the accepted `ctl start` and SIGTERM
# Needs jq. Not part of the test suite (it takes about a minute and reads a noisy figure):
# alternate two builds' runs and compare them run by run.
set -u -o pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
VSERVO=${1:-$REPO/target/release/vservo}
SIM=${2:-${SIM_ROBOT:-$REPO/target/release/sim-robot}}
CONFIG_SRC=$REPO/config/vservo.toml
RUN_S=${RUN_S:-21}

die() { echo "daemon20: $*" >&2; exit 1; }
[ -x "$VSERVO" ] || die "no vservo binary at $VSERVO"
[ -x "$SIM" ] || die "no sim-robot binary at $SIM (build it: cargo build --release -p sim-robot, or pass it as 2nd arg / SIM_ROBOT=)"
command -v jq >/dev/null || die "jq is needed"
VSERVO=$(realpath "$VSERVO"); SIM=$(realpath "$SIM")

W=$(mktemp -d /tmp/daemon20.XXXXXX)
SIM_PID= RUN_PID=
cleanup() {
    for p in $RUN_PID $SIM_PID; do
        if kill -0 "$p" 2>/dev/null; then
            kill -TERM "$p" 2>/dev/null
            for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
            kill -KILL "$p" 2>/dev/null
            wait "$p" 2>/dev/null
        fi
    done
    if [ "${KEEP:-0}" = 1 ]; then echo "daemon20: kept $W" >&2; else rm -rf "$W"; fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# Keep systemd's variables out of it (no notify socket, no state dir: no run marker).
unset NOTIFY_SOCKET WATCHDOG_USEC WATCHDOG_PID STATE_DIRECTORY RUNTIME_DIRECTORY

echo "vservo:    $VSERVO ($("$VSERVO" --version))"
echo "sim-robot: $SIM"
echo "work dir:  $W"

# (1)+(2) The teaching video, reference and link key.
if [ -n "${TEACH_DIR:-}" ]; then
    D=$(realpath "$TEACH_DIR")
    echo "teaching material: reusing $D"
else
    D=$W/D
    echo "vservo demo --duration 20 --out $D ..."
    "$VSERVO" demo --duration 20 --out "$D" >"$W/demo.log" 2>&1 \
        || { tail -20 "$W/demo.log" >&2; die "vservo demo failed"; }
    grep -E '^run |teaching video' "$W/demo.log" | sed 's/^/  demo: /'
fi
for f in reference.csv teach link.key; do [ -e "$D/$f" ] || die "$D/$f missing"; done
KEY=$D/link.key
chmod 600 "$KEY"   # vservo run exits 77 if group/others can read it
echo "  teach/: $(ls "$D/teach" | wc -l) frames, reference.csv: $(grep -vc '^#' "$D/reference.csv") lines"

# (3) The shipped config, only paths and the robot address changed (as
# crates/vservo/tests/operator_start.rs's the_shipped_config_... test does).
SOCK=$W/ctl.sock
CFG=$W/vservo.toml

# (4) sim-robot on a free loopback port, its defaults = the demo's sim settings.
"$SIM" --listen 127.0.0.1:0 --key-file "$KEY" >"$W/sim.out" 2>"$W/sim.err" &
SIM_PID=$!
ADDR=
for _ in $(seq 100); do
    ADDR=$(sed -n 's/^sim-robot listening on //p' "$W/sim.out" | head -1)
    [ -n "$ADDR" ] && break
    kill -0 "$SIM_PID" 2>/dev/null || break
    sleep 0.1
done
[ -n "$ADDR" ] || { cat "$W/sim.err" >&2; die "sim-robot did not come up"; }
echo "sim-robot listening on $ADDR (pid $SIM_PID)"

sed -e "s|^file = \"reference.csv\"|file = \"$D/reference.csv\"|" \
    -e "s|^# frames = \"teach/\"|frames = \"$D/teach\"|" \
    -e "s|^robot = \"127.0.0.1:7700\"|robot = \"$ADDR\"|" \
    -e "s|^key-file = \"/etc/vservo/link.key\"|key-file = \"$KEY\"|" \
    -e "s|^ctl-socket = \"/run/vservo/ctl.sock\"|ctl-socket = \"$SOCK\"|" \
    "$CONFIG_SRC" >"$CFG"
changed=$(diff "$CONFIG_SRC" "$CFG" | grep -c '^>')
[ "$changed" = 5 ] || { diff "$CONFIG_SRC" "$CFG" >&2; die "expected 5 changed config lines, got $changed"; }
"$VSERVO" run --check --config "$CFG" >/dev/null 2>"$W/check.err" \
    || { cat "$W/check.err" >&2; die "config check failed"; }

"$VSERVO" run --config "$CFG" >"$W/run.out" 2>"$W/run.err" &
RUN_PID=$!
echo "vservo run (pid $RUN_PID)"

ctl() { "$VSERVO" ctl --socket "$SOCK" "$@"; }
# Wait for the link and a first good measurement (can_start), then start.
ok=
for _ in $(seq 300); do
    kill -0 "$RUN_PID" 2>/dev/null || { cat "$W/run.err" >&2; die "vservo run exited early"; }
    if [ "$(ctl status --json 2>/dev/null | jq -r '.can_start' 2>/dev/null)" = true ]; then ok=1; break; fi
    sleep 0.1
done
[ -n "$ok" ] || { tail -20 "$W/run.err" >&2; die "never ready to start (can_start) within 30 s"; }
ok=
for _ in $(seq 100); do
    if ctl start >"$W/start.out" 2>&1; then ok=1; break; fi
    sleep 0.1
done
[ -n "$ok" ] || { cat "$W/start.out" >&2; tail -20 "$W/run.err" >&2; die "ctl start refused"; }
echo "ctl start accepted; SIGTERM in $RUN_S s"
sleep "$RUN_S"
STATE=$(ctl status --json 2>/dev/null | jq -r '.state' 2>/dev/null)
kill -TERM "$RUN_PID"
for _ in $(seq 100); do kill -0 "$RUN_PID" 2>/dev/null || break; sleep 0.1; done
wait "$RUN_PID"; RC=$?
RUN_PID=
kill -TERM "$SIM_PID" 2>/dev/null; wait "$SIM_PID" 2>/dev/null; SIM_PID=

SUMMARY=$(tail -1 "$W/run.out")
echo "$SUMMARY" | jq -e . >/dev/null 2>&1 || { tail -20 "$W/run.err" >&2; die "no JSON summary (exit $RC)"; }
grep -E 'WARN|ERROR' "$W/run.err" | grep -v 'SIGTERM: stopping' | sed 's/^/  log: /' | head -10
echo "exit code $RC, state before SIGTERM: $STATE"
echo "summary: $SUMMARY"
echo "$SUMMARY" | jq -r '
  def p(k): if .[k] == null then "\(k): n/a"
            else "\(k): p50 \(.[k].p50_us) us, p99 \(.[k].p99_us) us, max \(.[k].max_us) us (n \(.[k].count))" end;
  p("arrival_to_command"), p("capture_to_command"), p("handoff"), p("tick_lateness"),
  "late_key_sets: \(.late_key_sets)   warm_starts: \(.warm_starts)",
  "frames received \(.frames_received), processed \(.frames_processed), skipped \(.frames_skipped), vision errors \(.vision_errors)",
  "ticks \(.ticks), commands \(.commands), connects \(.connects), final_state \(.final_state)"'
