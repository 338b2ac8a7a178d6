"""redlink.messages: the .msg files as the schema of the data path.

* The layouts, the generated encoder and decoder agree with rosbags' own CDR serializer
  (an independent implementation of the same rules) for ResolverState, CartesianTarget,
  ControllerState and the common interfaces the nodes send.
* The column spec and RunData's series follow the .msg: every numeric ResolverState field.
* ResolverState.null_space_velocity: gradient projection's ‖(I − J⁺J) q̇‖ equals the
  textbook formula with numpy's pseudo-inverse; 0 for the optimum resolver and gain 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from redlink import messages
from redlink.analysis.bag import installed_typestore
from redlink.analysis.loaders import COLUMN_SPEC, RESOLVER_SERIES, RunData

RS = "redlink_msgs/msg/ResolverState"


@pytest.fixture(scope="module")
def store():
    return installed_typestore()


def _rosbags_resolver_state(store, rng, text="ok ✓"):
    T = store.types
    values = {f.name: (float(rng.normal()) if f.type == "float64" else int(rng.integers(0, 7)))
              for f in messages.fields(RS)[1:] if f.type in messages.PRIMITIVES and not f.seq}
    msg = T[RS](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=345),
                                                frame_id=""),
                objective="manipulability", redundant_parameters=rng.normal(size=3), status_text=text,
                **values)
    return msg, bytes(store.serialize_cdr(msg, RS))


def test_resolver_state_codec_equals_rosbags(store):
    rng = np.random.default_rng(3)
    for text in ("", "ok", "ünïcödé ✓"):
        msg, ref = _rosbags_resolver_state(store, rng, text)
        got = messages.decoder(RS)(ref)
        assert got is not None and got.stamp_ns == 12 * messages.NS + 345
        for f in messages.fields(RS)[1:]:
            a, b = getattr(got, f.name), getattr(msg, f.name)
            assert np.array_equal(np.asarray(a), np.asarray(b)), f.name
        assert messages.encoder(RS)(got, got.stamp_ns, got.frame_id) == ref


def test_decoder_refuses_malformed(store):
    _msg, ref = _rosbags_resolver_state(store, np.random.default_rng(1))
    dec = messages.decoder(RS)
    assert dec(b"\x01" + ref[1:]) is None                     # big-endian / wrong encapsulation
    for cut in range(len(ref) - 1):
        assert dec(ref[:cut]) is None, cut
    assert dec(ref + bytes(64)) is None                       # far too many trailing bytes


@pytest.mark.parametrize("msgtype, shape", [
    ("rosgraph_msgs/msg/Clock", ()),
    ("geometry_msgs/msg/PoseStamped", (5,)),
    ("redlink_msgs/msg/CartesianTarget", (5,)),
])
def test_fixed_layouts_equal_rosbags(store, msgtype, shape):
    """The layout packs the same bytes as rosbags for messages of fixed shape."""
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    header = T["std_msgs/msg/Header"](stamp=Time(sec=3, nanosec=4), frame_id="base")
    if msgtype.endswith("Clock"):
        msg, args = T[msgtype](clock=Time(sec=3, nanosec=4)), (3, 4)
    elif msgtype.endswith("PoseStamped"):
        P, Q = T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0), T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=0.5, w=0.75)
        msg = T[msgtype](header=header, pose=T["geometry_msgs/msg/Pose"](position=P, orientation=Q))
        args = (3, 4, 5, b"base", 1.0, 2.0, 0.0, 0.0, 0.0, 0.5, 0.75)
    else:
        vals = dict(x=1.0, y=2.0, phi=0.3, x_dot=0.1, y_dot=0.2, phi_dot=0.0, x_ddot=0.0, y_ddot=1.0,
                    phi_ddot=0.0)
        msg = T[msgtype](header=header, phi_specified=True, index=7, final=False, **vals)
        args = (3, 4, 5, b"base", *vals.values(), True, 7, False)
    ref = bytes(store.serialize_cdr(msg, msgtype))
    assert messages.layout(msgtype, shape).pack(messages.ENCAPSULATION, *args) == ref


def test_unknown_type_names_itself():
    with pytest.raises(KeyError, match="redlink_msgs/msg/Nope"):
        messages.fields("redlink_msgs/msg/Nope")


def test_columns_and_run_data_follow_the_msg():
    numeric = messages.numeric_fields(RS)
    assert set(RESOLVER_SERIES) == set(numeric) - {"index"}
    assert "null_space_velocity" in RESOLVER_SERIES
    spec = COLUMN_SPEC["/resolver_state"][1]
    assert all(spec[f].rstrip("?") == messages.columns(RS)[f] for f in RESOLVER_SERIES)
    run = RunData(source="x", kind="runner")
    run.tau_index = np.array([0.5])
    assert run.resolver["tau"] is run.tau_index


# ----------------------------------------------------------------------------- the added field

def _textbook_null_norm(J, qd):
    N = np.eye(J.shape[1]) - np.linalg.pinv(J) @ J
    return float(np.linalg.norm(N @ qd))


@pytest.mark.parametrize("scenario, overrides", [
    ("lecture_4r_B", {"resolver.method": "gradient_projection"}),
    ("lecture_4r_B", {"resolver.method": "gradient_projection", "resolver.objective": "manipulability"}),
])
def test_null_space_velocity_is_the_textbook_projection(scenario, overrides):
    from redlink import scenario as sc
    from redlink.config import load_scenario

    cfg = load_scenario(scenario, overrides)
    mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
    q0, _ = sc.initial_state(cfg, mech, traj)
    res = sc.build_resolver(cfg, mech)
    res.reset(q0)
    seen = 0
    for k in range(1, 300):
        s = traj.sample(k * 1e-3, index=k)
        out = res.step(s, 1e-3)
        if not out.has_setpoint or out.held:
            continue
        J = mech.jacobian(out.q)
        if res.uses_posture(s):
            J = np.vstack((J, np.ones(mech.n)))
        ref = _textbook_null_norm(J, out.qd)
        assert out.null_space_velocity == pytest.approx(ref, rel=1e-9, abs=1e-12), k
        seen += out.null_space_velocity > 1e-9
    assert seen > 100          # the self-motion is there, not zero by accident


def test_null_space_velocity_is_zero_without_a_null_space_term():
    from redlink import scenario as sc
    from redlink.config import load_scenario

    for overrides in ({"resolver.method": "optimum"},
                      {"resolver.method": "gradient_projection", "resolver.gain": 0.0}):
        cfg = load_scenario("lecture_4r_B", overrides)
        mech, traj = sc.build_mechanism(cfg), sc.build_trajectory(cfg)
        q0, _ = sc.initial_state(cfg, mech, traj)
        res = sc.build_resolver(cfg, mech)
        res.reset(q0)
        for k in range(1, 50):
            assert res.step(traj.sample(k * 1e-3, index=k), 1e-3).null_space_velocity == 0.0
