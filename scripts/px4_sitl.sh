#!/usr/bin/env bash
# Fly a mission with ibsmc-fly against a real PX4 SITL: PX4 v1.15 (tested recipe's
# version), the SIH quadrotor (airframe 10040_sihsim_quadx: PX4's own simulator inside
# the PX4 process, no Gazebo), headless. docs/px4_sitl.md explains every step.
#
#   PX4_DIR=~/PX4-Autopilot scripts/px4_sitl.sh [MISSION] [ibsmc-fly options...]
#
# PX4_DIR   a PX4-Autopilot checkout (git checkout v1.15.4; Tools/setup/ubuntu.sh once);
#           built here if build/px4_sitl_default/bin/px4 is missing (make px4_sitl_default)
# SPEED     PX4_SIM_SPEED_FACTOR (default 1: real time; SIH honours it)
# INSTANCE  PX4 instance (default 0): offboard link PX4 14580+i -> 14540+i
# OUT       where the logs go (default out/px4_sitl)
#
# It starts PX4 in daemon mode (px4 -d), waits for its offboard port, sets the parameters
# an offboard flight without RC or ground station needs (px4-param, the PX4 shell's
# client), flies MISSION (default missions/hover.yaml) with ibsmc-fly over
# udp://:14540+i, writes the CSV log, the ULog of the flight and the summary, and stops
# PX4. Exit code: ibsmc-fly's.
set -euo pipefail
cd "$(dirname "$0")/.."
: "${PX4_DIR:?set PX4_DIR to a PX4-Autopilot checkout (v1.15, its toolchain installed)}"
SPEED=${SPEED:-1}
INSTANCE=${INSTANCE:-0}
OUT=${OUT:-out/px4_sitl}
MISSION=${1:-missions/hover.yaml}
shift || true
BUILD="$PX4_DIR/build/px4_sitl_default"
FLY=${FLY:-.venv/bin/ibsmc-fly}
mkdir -p "$OUT"

if [ ! -x "$BUILD/bin/px4" ]; then
    echo "px4_sitl: building PX4 SITL in $PX4_DIR (make px4_sitl_default)" >&2
    make -C "$PX4_DIR" px4_sitl_default >"$OUT/build.log" 2>&1
fi

echo "px4_sitl: starting PX4 SITL (sihsim_quadx, instance $INSTANCE, speed $SPEED)" >&2
PX4_SIM_MODEL=sihsim_quadx PX4_SIM_SPEED_FACTOR=$SPEED HEADLESS=1 \
    "$BUILD/bin/px4" -d -i "$INSTANCE" >"$OUT/px4.log" 2>&1 &
PX4_PID=$!
stop_px4() { kill -INT "$PX4_PID" 2>/dev/null || true; wait "$PX4_PID" 2>/dev/null || true; }
trap stop_px4 EXIT

port=$((14580 + INSTANCE))
for _ in $(seq 1 120); do
    if ss -lun 2>/dev/null | grep -q ":$port "; then break; fi
    if ! kill -0 "$PX4_PID" 2>/dev/null; then
        echo "px4_sitl: PX4 exited at start; see $OUT/px4.log" >&2; tail -20 "$OUT/px4.log" >&2
        exit 1
    fi
    sleep 0.5
done

# Offboard without RC and without a ground station (docs/px4_sitl.md, "Parameters"):
#   COM_RC_IN_MODE 4  stick input disabled: no RC / joystick checks (SITL sets 1)
#   NAV_DLL_ACT 0     no data-link-loss action (gz_x500 sets 2; SIH keeps PX4's 0)
#   COM_OBL_RC_ACT 5  offboard lost: Hold (PX4's 0, Position mode, needs sticks)
#   COM_OF_LOSS_T is left as PX4 sets it (1 s, times PX4_SIM_SPEED_FACTOR in SITL's rcS);
#   ibsmc-fly reads it from the vehicle
for p in "COM_RC_IN_MODE 4" "NAV_DLL_ACT 0" "COM_OBL_RC_ACT 5"; do
    # shellcheck disable=SC2086
    "$BUILD/bin/px4-param" --instance "$INSTANCE" set $p >>"$OUT/px4.log" 2>&1
done

echo "px4_sitl: flying $MISSION" >&2
set +e
"$FLY" "$MISSION" --connect "udp://:$((14540 + INSTANCE))" --log "$OUT/flight.csv" \
    --ulog "$OUT/flight.ulg" --summary-json "$OUT/summary.json" --timeout 120 "$@"
code=$?
set -e
echo "px4_sitl: ibsmc-fly exited $code; logs in $OUT (PX4's own ULog under $BUILD/rootfs/$INSTANCE/log)" >&2
exit $code
