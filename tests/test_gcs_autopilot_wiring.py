"""The autopilot process's GCS wiring (``autopilot/__main__.py``): the parameter file is loaded before the
components are built from it, every parameter owner is bound to the store, and bad input (a GCS address, a
parameter file, ``--params`` without ``--gcs``) is a one-line error with exit status 2 before any link."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from autopilot.__main__ import make_gcs, make_store, param_file
from autopilot.control.registry import make_controller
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


def test_command_line_gain_wins_over_the_file(tmp_path):
    from autopilot.__main__ import gain_overrides_to_store
    from autopilot.control.gains import override_gains

    (tmp_path / "params.parm").write_text("NL_RATE_RP_KP,0.5\nNL_RATE_RP_KI,0.05\n")
    store = make_store(_args(tmp_path), default_gains("nonlinear", "ingenuity"))
    gains = override_gains(store.instance("gains"), ["rate_rp.kp=0.8"])
    gain_overrides_to_store(store, ["rate_rp.kp=0.8"])
    assert gains.rate_rp.kp == 0.8 and gains.rate_rp.ki == 0.05          # flag over file, file over default
    assert store.get("NL_RATE_RP_KP") == 0.8 and store.instance("gains") == gains
    assert "NL_RATE_RP_KP,0.5" in (tmp_path / "params.parm").read_text()  # the file is not rewritten by a flag


def test_main_builds_everything_then_waits_for_the_simulator(tmp_path, capsys):
    """The whole start-up of ``python -m autopilot --gcs ... --gain ... --log DIR`` (store, file, controller,
    estimator, navigator, endpoint) runs; with no simulator it ends with the link error (exit 1)."""
    import signal

    from autopilot.__main__ import main

    (tmp_path / "params.parm").write_text("WPNAV_SPEED,1.5\n")
    old = signal.getsignal(signal.SIGTERM)
    try:
        code = main(["--instance", "49", "--connect-timeout", "0.5", "--gcs", "udpin:127.0.0.1:0", "--feedback",
                     "ekf", "--gain", "rate_rp.kp=0.8", "--log", str(tmp_path)])
    finally:
        signal.signal(signal.SIGTERM, old)
    err = capsys.readouterr().err
    assert code == 1, err
    assert "(1 values loaded)" in err and "error: autopilot: no simulator" in err and "Traceback" not in err
