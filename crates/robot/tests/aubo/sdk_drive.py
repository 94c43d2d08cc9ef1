"""Drives the `deploy aubo-sim` controller simulator with the vendor SDK (pyaubo-sdk 0.24.1).

Usage: sdk_drive.py PORT SCENARIO [TARGET_JSON [POSE_JSON]]
  move:      connect, login, getRobotNames, getRobotInterface(name).getRobotState()
             .getJointPositions(), getMotionControl().moveJoint(q, a, v, 0, 0), wait for
             arrival (getExecId back to -1, as the SDK examples' waitArrival), read the joints
             again, then try a target outside the joint limits.
  frames:    the calls the Rust client makes in tests/aubo.rs `sdk_and_rust_frames_match`, in
             the same order with the same arguments, for the simulator's frame log.
  bad_login: log in with a wrong password (and try a call if login returns).
Prints one JSON object. Run by crates/robot/tests/aubo.rs; needs `pip install pyaubo-sdk==0.24.1`.
"""

import json
import sys
import time

import pyaubo_sdk

A, V = 1.2, 0.8  # rad/s^2, rad/s


def main():
    port, scenario = int(sys.argv[1]), sys.argv[2]
    out = {}
    c = pyaubo_sdk.RpcClient()
    c.setRequestTimeout(3000)
    out["connect"] = c.connect("127.0.0.1", port)
    if scenario == "bad_login":
        c.setRequestTimeout(500)
        # The SDK's login does not read the login reply, but asks getRobotNames right after;
        # that call fails once the controller has closed the connection.
        try:
            out["login"] = c.login("aubo", "wrong-password")
            c.getRobotNames()
            out["after"] = "call succeeded"
        except Exception as e:  # pyaubo_sdk.AuboException
            out["login_error"] = str(e)
        print(json.dumps(out))
        return
    out["login"] = c.login("aubo", "123456")
    names = c.getRobotNames()
    out["names"] = names
    robot = c.getRobotInterface(names[0])
    state, motion = robot.getRobotState(), robot.getMotionControl()
    target = json.loads(sys.argv[3])
    if scenario == "frames":
        out["start"] = state.getJointPositions()
        out["move"] = motion.moveJoint(target, A, V, 0, 0)
        out["exec_id"] = motion.getExecId()
        out["stop_joint"] = motion.stopJoint(2.0)
        out["stop_move"] = motion.stopMove(True, True)
        out["move_line"] = motion.moveLine(json.loads(sys.argv[4]), 1.0, 0.1, 0, 0)
        out["stop_line"] = motion.stopMove(True, True)
        print(json.dumps(out))
        return
    out["start"] = state.getJointPositions()
    t0 = time.monotonic()
    out["move"] = motion.moveJoint(target, A, V, 0, 0)
    out["exec_id_after_move"] = motion.getExecId()
    while motion.getExecId() != -1:
        if time.monotonic() - t0 > 30:
            out["arrival_timeout"] = True
            break
        time.sleep(0.005)
    out["arrival_s"] = time.monotonic() - t0
    out["end"] = state.getJointPositions()
    out["steady"] = state.isSteady()
    try:
        motion.moveJoint([0.0, 0.0, 3.5, 0.0, 0.0, 0.0], A, V, 0, 0)
        out["out_of_limits"] = "accepted"
    except Exception as e:
        out["out_of_limits_error"] = str(e)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
