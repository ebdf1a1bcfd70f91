"""The autopilot process's GCS wiring (``autopilot/__main__.py``): the parameter file is loaded before the
components are built from it, every parameter owner is bound to the store, and bad input (a GCS address, a
parameter file, ``--params`` without ``--gcs``) is a one-line error with exit status 2 before any link."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from autopilot.__main__ import make_gcs, make_store, param_file
from autopilot.control.base import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.hil_link import build_core
from autopilot.hover_model import HoverModel


def _args(tmp_path, **kw):
    base = dict(controller="nonlinear", vehicle="ingenuity", params=None, log=str(tmp_path))
    base.update(kw)
    return SimpleNamespace(**base)


def _vehicle(tmp_path, feedback="ekf", **kw):
    args = _args(tmp_path, **kw)
    model = HoverModel.load(args.vehicle)
    store = make_store(args, default_gains(args.controller, args.vehicle))
    ctrl = make_controller(args.controller, model, store.instance("gains"))
    core = build_core(model, ctrl, None, feedback, ekf_params=store.instance("ekf"))
    gcs, nav = make_gcs("udpin:127.0.0.1:0", core, 48, Home(*JEZERO_HOME), store,
                        lambda g: make_controller(args.controller, model, g))
    return store, core, gcs, nav


def test_param_file_path_rules(tmp_path):
    assert param_file(_args(tmp_path)) == str(tmp_path / "params.parm")
    assert param_file(_args(tmp_path, params="x.parm")) == "x.parm"
    assert param_file(_args(tmp_path, log=None)) is None


def test_file_values_reach_the_components_they_build(tmp_path):
    (tmp_path / "params.parm").write_text("WPNAV_SPEED,1.25\nNL_RATE_RP_KP,0.5\nEKF_GYR_NOISE,0.002\n")
    store, core, gcs, nav = _vehicle(tmp_path)
    try:
        assert nav.params.wp_speed == 1.25 and nav.speed == 1.25
        assert core.controller.gains.rate_rp.kp == 0.5
        assert core.estimator.p.gyr_noise == 0.002
        assert store.path == tmp_path / "params.parm"
    finally:
        gcs.close()


def test_every_owner_is_bound(tmp_path):
    store, core, gcs, nav = _vehicle(tmp_path)
    try:
        assert store.set("WPNAV_SPEED", 3.0).ok and nav.params.wp_speed == 3.0          # live
        old = core.controller
        assert store.set("NL_RATE_RP_KP", 0.7).ok                                       # disarmed: new controller
        assert core.controller is not old and core.controller.gains.rate_rp.kp == 0.7
        nav.armed = True
        ch = store.set("NL_RATE_RP_KP", 0.9)                                             # armed: refused, kept
        assert not ch.ok and "disarmed" in ch.reason and core.controller.gains.rate_rp.kp == 0.7
        assert store.get("NL_RATE_RP_KP") == 0.7
        nav.armed = False
        assert store.set("EKF_GYR_NOISE", 0.003).ok                                     # saved, next start
        assert "EKF_GYR_NOISE,0.003" in (tmp_path / "params.parm").read_text()
        assert "WPNAV_SPEED,3" in (tmp_path / "params.parm").read_text()
    finally:
        gcs.close()


@pytest.mark.parametrize("extra, words", [
    (["--gcs", "udp:10.1.2.3:14550"], "127.0.0.1"),
    (["--params", "p.parm"], "--params needs --gcs"),
    (["--gcs", "udp:127.0.0.1:15480", "--params", "BAD"], "BAD.parm:1"),
], ids=["remote-address", "params-without-gcs", "corrupt-file"])
def test_bad_gcs_input_is_a_one_line_error_exit_2(tmp_path, capsys, extra, words):
    """``python -m autopilot``'s main in process: each refusal comes before any simulator link."""
    import signal

    from autopilot.__main__ import main

    extra = [str(tmp_path / "BAD.parm") if a == "BAD" else a for a in extra]
    (tmp_path / "BAD.parm").write_text("NOT_A_PARAM,1\n")
    old = signal.getsignal(signal.SIGTERM)
    try:
        code = main(["--instance", "48", "--connect-timeout", "1", *extra])
    finally:
        signal.signal(signal.SIGTERM, old)
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("autopilot: parameters")]
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert words.lower() in err[0].lower(), err[0]
