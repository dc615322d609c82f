"""The request parser: every bad request is a ProtocolError that names the problem."""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.daemon import protocol as P

LIM = {"joint1": P.Limits(-3.0, 3.0, 10.0, 100.0, 1000.0)}


def parse(obj):
    return P.parse_request(obj, LIM, "joint1")


def perr(obj) -> P.ProtocolError:
    with pytest.raises(P.ProtocolError) as ei:
        parse(obj)
    return ei.value


def test_good_move_in_both_waypoint_forms():
    r = parse({"id": 3, "cmd": "move", "waypoints": [{"q": 1, "T": 0.5},
                                                    [0.5, 0.0, 0.0, None, 0.25]]})
    assert r.cmd == "move" and r.axis == "joint1" and r.id == 3
    assert r.waypoints == (P.Waypoint(1.0, 0.5), P.Waypoint(0.5, 0.25, 0.0, 0.0, None))


@pytest.mark.parametrize("obj, code, text", [
    ([1, 2], P.E_REQUEST, "a request is a JSON object, got a list"),
    ({"id": 1}, P.E_REQUEST, "cmd: missing"),
    ({"cmd": 5}, P.E_REQUEST, "cmd: expected a string, got a number"),
    ({"cmd": "fly"}, P.E_UNKNOWN, "unknown command 'fly'"),
    ({"cmd": "status", "verbose": True}, P.E_REQUEST, "status: unknown field 'verbose'"),
    ({"cmd": "move"}, P.E_REQUEST, "move: waypoints: missing"),
    ({"cmd": "move", "waypoints": {}}, P.E_REQUEST, "waypoints: expected a list, got an object"),
    ({"cmd": "move", "waypoints": []}, P.E_WAYPOINT, "waypoints: empty list"),
    ({"cmd": "enable", "axis": 1}, P.E_REQUEST, "axis: expected a string"),
    ({"cmd": "enable", "axis": "joint9"}, P.E_AXIS, "no axis 'joint9'"),
    ({"cmd": "move", "waypoints": [{"q": math.nan, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].q: must be finite, got nan"),
    ({"cmd": "move", "waypoints": [{"q": 1, "T": 0}]}, P.E_WAYPOINT,
     "waypoints[0].T: duration must be > 0 s, got 0"),
    ({"cmd": "move", "waypoints": [{"q": 1, "T": 1}, {"q": 1, "T": -2}]}, P.E_WAYPOINT,
     "waypoints[1].T: duration must be > 0 s, got -2"),
    ({"cmd": "move", "waypoints": [{"q": 1}]}, P.E_WAYPOINT, "waypoints[0].T: required"),
    ({"cmd": "move", "waypoints": [{"q": None, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].q: required (a number), got null"),
    ({"cmd": "move", "waypoints": [{"q": 4, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].q: 4 rad is beyond the position limits [-3, 3] rad"),
    ({"cmd": "move", "waypoints": [{"q": 0, "v": -11, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].v: |-11| rad/s is beyond the limit 10 rad/s"),
    ({"cmd": "move", "waypoints": [{"q": 0, "a": 1e3, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].a: |1000| rad/s^2 is beyond the limit 100"),
    ({"cmd": "move", "waypoints": [{"q": 0, "j": math.inf, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].j: must be finite"),
    ({"cmd": "move", "waypoints": [{"q": "1", "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].q: expected a number or null, got a string"),
    ({"cmd": "move", "waypoints": [{"q": True, "T": 1}]}, P.E_WAYPOINT,
     "waypoints[0].q: expected a number or null, got a boolean"),
    ({"cmd": "move", "waypoints": [[1, 2]]}, P.E_WAYPOINT, "[q, v, a, j, T] (5 entries), got 2"),
    ({"cmd": "move", "waypoints": [{"q": 0, "T": 1, "x": 0}]}, P.E_WAYPOINT,
     "waypoints[0].x: unknown field"),
    ({"cmd": "move", "waypoints": [7]}, P.E_WAYPOINT, "expected an object or a list"),
    ({"cmd": "subscribe", "decimation": 0}, P.E_REQUEST, "decimation: must be 1.."),
    ({"cmd": "subscribe", "decimation": 2.5}, P.E_REQUEST, "decimation: expected an integer"),
    ({"cmd": "status", "id": [1]}, P.E_REQUEST, "id: expected a number, a string or null"),
])
def test_bad_requests_name_the_problem(obj, code, text):
    e = perr(obj)
    assert e.code == code and text in e.message, e.message


def test_request_id_is_kept_in_errors():
    assert perr({"id": 42, "cmd": "fly"}).req_id == 42
    assert perr({"id": "a", "cmd": "move", "waypoints": [{"q": 9, "T": 1}]}).req_id == "a"


def test_axis_required_with_several_axes():
    lim = {"a": P.Limits(), "b": P.Limits()}
    with pytest.raises(P.ProtocolError, match=r"axis \(one joint\) or joints: required with "
                                              "several axes"):
        P.parse_request({"cmd": "move", "waypoints": [{"q": 0, "T": 1}]}, lim, None)


def test_decode_line():
    assert P.decode_line(b'{"cmd": "ping"}') == {"cmd": "ping"}
    with pytest.raises(P.ProtocolError, match="malformed JSON at column 9"):
        P.decode_line(b'{"cmd": }')
    with pytest.raises(P.ProtocolError, match="not UTF-8 at byte 1"):
        P.decode_line(b'{\xff}')
    with pytest.raises(P.ProtocolError, match="nested too deeply"):
        P.decode_line(b"[" * 100_000)


def test_encode_has_no_nan_and_one_line():
    line = P.ok_reply(1, {"x": math.nan, "y": (1, 2)})
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    assert json.loads(line) == {"id": 1, "ok": True, "result": {"x": None, "y": [1, 2]}}


def test_planner_waypoints_shift_T():
    pytest.importorskip("servo_rt.planner")
    wps = [P.Waypoint(1.0, 0.5), P.Waypoint(2.0, 0.25, 0.0, 0.0, 0.0)]
    out = P.planner_waypoints((0.0, 0.0, 0.0, 0.0), wps)
    assert [(w.q, w.T) for w in out] == [(0.0, 0.5), (1.0, 0.25), (2.0, None)]
    assert out[1].singular and not out[2].singular


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
    max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.one_of(json_values, st.fixed_dictionaries(
    {"cmd": st.sampled_from(P.COMMANDS)},
    optional={"id": json_values, "axis": json_values, "waypoints": json_values,
              "decimation": json_values, "fields": json_values})))
def test_fuzz_only_protocol_errors(obj):
    try:
        r = parse(obj)
    except P.ProtocolError as e:
        assert e.code in (P.E_REQUEST, P.E_UNKNOWN, P.E_WAYPOINT, P.E_AXIS) and e.message
        return
    for w in r.waypoints:   # whatever passes is finite, positive T and within limits
        assert math.isfinite(w.q) and w.T > 0 and -3 <= w.q <= 3


def test_at_most_max_waypoints_in_one_request():
    wps = [{"q": 0.001 * i, "T": 0.01} for i in range(P.MAX_WAYPOINTS + 1)]
    assert len(parse({"cmd": "append", "waypoints": wps[:-1]}).waypoints) == P.MAX_WAYPOINTS
    e = perr({"cmd": "move", "waypoints": wps})
    assert e.code == P.E_WAYPOINT
    assert f"{P.MAX_WAYPOINTS + 1} in one request, more than {P.MAX_WAYPOINTS}; stream them " \
           "with append" in str(e)
    # a full request of q:T waypoints fits in a line of the default length (64 KiB), and its
    # segments in the C segment queue
    from servo_rt.core.ffi import lib
    from servo_rt.daemon.config import ControlSection
    line = P.request_line("move", 1, waypoints=[{"q": -123.456789012345, "T": 0.0123456789012}
                                                for _ in range(P.MAX_WAYPOINTS)])
    assert len(line) <= ControlSection().max_line_bytes
    assert P.MAX_WAYPOINTS + 1 <= lib.SRT_QUEUE_CAP


def test_joint_space_waypoints_are_checked_per_joint() -> None:
    from servo_rt.daemon.protocol import Limits, ProtocolError, parse_request

    lims = {"j1": Limits(-1.0, 1.0), "j2": Limits(-10.0, 10.0, velocity_rad_s=2.0)}
    req = parse_request({"cmd": "move", "joints": ["j2", "j1"], "waypoints": [
        {"T": 0.5, "q": [5.0, 0.5]}, {"T": 0.25, "q": [6.0, 0.9], "v": [1.5, None]}]}, lims)
    assert req.axis is None and req.joints is not None and list(req.joints) == ["j2", "j1"]
    assert [(w.q, w.T, w.v) for w in req.joints["j2"]] == [(5.0, 0.5, None), (6.0, 0.25, 1.5)]
    assert [(w.q, w.v) for w in req.joints["j1"]] == [(0.5, None), (0.9, None)]

    def err(doc: dict) -> str:
        with pytest.raises(ProtocolError) as e:
            parse_request({"cmd": "move", **doc}, lims)
        return e.value.message

    assert "waypoints[0].j1.q: 5 rad is beyond the position limits [-1, 1]" in err(
        {"joints": ["j1"], "waypoints": [{"T": 1, "q": [5.0]}]})
    assert "waypoints[0].j2.v: |3| rad/s is beyond the limit 2 rad/s" in err(
        {"joints": ["j1", "j2"], "waypoints": [{"T": 1, "q": [0, 0], "v": [0, 3]}]})
    assert "waypoints[0].q: expected a list of 2 values" in err(
        {"joints": ["j1", "j2"], "waypoints": [{"T": 1, "q": [0]}]})
    assert "joints: no axis 'j9'" in err({"joints": ["j9"], "waypoints": [{"T": 1, "q": [0]}]})
    assert "joints: 'j1' given twice" in err(
        {"joints": ["j1", "j1"], "waypoints": [{"T": 1, "q": [0, 0]}]})
    assert "give axis (one joint) or joints, not both" in err(
        {"axis": "j1", "joints": ["j1"], "waypoints": [{"T": 1, "q": [0]}]})
    assert "waypoints[0].j1.T: duration must be > 0 s" in err(
        {"joints": ["j1"], "waypoints": [{"T": 0, "q": [0]}]})


def test_ctl_joint_space_arguments() -> None:
    from servo_rt.cli.cmd_ctl import parse_joint_waypoint_arg
    from servo_rt.errors import InputError

    assert parse_joint_waypoint_arg("1,-1,0.5:0.8", 3, "w") == {"q": [1.0, -1.0, 0.5], "T": 0.8}
    with pytest.raises(InputError, match="2 positions for 3 joints"):
        parse_joint_waypoint_arg("1,2:0.5", 3, "w")
    with pytest.raises(InputError, match="expected q1,q2,...:T"):
        parse_joint_waypoint_arg("1,2,3", 3, "w")


@pytest.mark.parametrize("extra, text", [
    ({"ramp": 0.05}, "ramp: only with profile trapezoid"),
    ({"profile": "trapezoid", "ramp": -1}, "ramp: expected a number > 0 s, got -1"),
    ({"profile": "trapezoid", "ramp": 0.05, "accel": 100.0}, "accel and ramp: give one"),
    ({"time_scale": 1}, "time_scale: expected true or false, got a number"),
    ({"time_scale": True, "more": True}, "time_scale: scales a whole request; not with more"),
])
def test_ramp_and_time_scale_are_checked(extra, text):
    e = perr({"cmd": "move", "waypoints": [{"q": 1, "T": 0.5}], **extra})
    assert e.code == P.E_REQUEST and text in e.message


def test_ramp_and_time_scale_reach_the_options():
    r = parse({"cmd": "move", "waypoints": [{"q": 1, "T": 0.5}], "profile": "trapezoid",
               "ramp": 0.05, "time_scale": True})
    assert r.options == {"profile": "trapezoid", "ramp": 0.05, "time_scale": True}
    e = perr({"cmd": "append", "waypoints": [{"q": 1, "T": 0.5}], "time_scale": True})
    assert "unknown field 'time_scale'" in e.message
