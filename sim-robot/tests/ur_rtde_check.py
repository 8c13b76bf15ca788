"""Reads sim-robot's UR personality through SDU's ur_rtde (a real RTDE client, not ours).

Usage: python ur_rtde_check.py SECONDS INTERVAL

Connects RTDEReceiveInterface("127.0.0.1") (always port 30004, the full default recipe), prints
{"ready": true, "version": ...} once connected, then one JSON object per sample for SECONDS
seconds, every INTERVAL seconds: the controller timestamp, TCP pose and speed, and the three
modes. The Rust test (ur_rtde.rs) compares them with the simulator's pose log.
"""

import json
import sys
import time

import rtde_receive


def main() -> int:
    seconds = float(sys.argv[1])
    interval = float(sys.argv[2])
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    print(json.dumps({"ready": True, "connected": r.isConnected()}), flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        # Each getter reads the latest packet: one that arrives between two getters would mix
        # two controller cycles in one sample. Keep a sample only when the timestamp read
        # after the other fields is the one read before (the packet did not change).
        stamp = r.getTimestamp()
        sample = {
            "timestamp": stamp,
            "pose": list(r.getActualTCPPose()),
            "speed": list(r.getActualTCPSpeed()),
            "robot_mode": r.getRobotMode(),
            "safety_mode": r.getSafetyMode(),
            "runtime_state": r.getRuntimeState(),
        }
        if r.getTimestamp() == stamp:
            print(json.dumps(sample), flush=True)
        time.sleep(interval)
    r.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
