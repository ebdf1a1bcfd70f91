"""Hand-written mutation probe over the plant model, the controllers and the analysis (issue 6).

mutmut and cosmic-ray rewrite the source through the import system or the AST and do not see into
numba's compiled (and cached) kernels, which is where ``sitl/model.py`` and ``autopilot/control/kernels.py``
keep their arithmetic.  This probe instead applies plausible single-point bugs as plain text edits, one
at a time, to a temporary copy of the working tree, runs a chosen fast subset of the tests against the
copy (``PYTHONPATH`` puts the copy first; numba recompiles what changed), and counts a mutant killed when
that subset fails.

    python bench/mutation_probe.py               # every mutant (tens of minutes on 2 cores)
    python bench/mutation_probe.py --list        # the mutants and their test subsets
    python bench/mutation_probe.py --only M03,C2 # some of them

Output: one line per mutant (``killed`` / ``SURVIVED`` / ``error`` and the seconds it took), then
``mutation_score <killed>/<total>`` and the survivors.  An unmutated baseline run of each subset comes
first (a failing baseline makes the probe meaningless: exit status 2).  Exit status 0 otherwise (the
survivors are reported, judged in docs/mutation.md, not failed on).  Not part of CI.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COPY = ("sitl", "autopilot", "gcs_tools", "tests", "bench", "pyproject.toml")

# test subsets (fast: seconds to a minute each on an idle 2-core machine)
MODEL_TESTS = ("tests/test_review_physics.py", "tests/test_plant.py", "tests/test_trim_linearize.py",
               "tests/test_shipped_model.py")
CONTROL_TESTS = ("tests/test_pid.py", "tests/test_controller_kernels.py", "tests/test_controller_attitude.py",
                 "tests/test_allocation_controllers.py", "tests/test_controller_windup.py",
                 "tests/test_controller_derivative.py")
ANALYSIS_TESTS = ("tests/test_review_physics.py",
                  "tests/test_review_params.py::test_fit_search_box_keeps_the_sign_of_each_parameter",
                  "tests/test_margins.py::test_gain_margins_upward_from_a_third_order_loop",
                  "tests/test_margins.py::test_gain_margins_of_a_conditionally_stable_loop",
                  "tests/test_trim_linearize.py", "tests/test_shipped_model.py")
SUBSETS = {"model": MODEL_TESTS, "control": CONTROL_TESTS, "analysis": ANALYSIS_TESTS}


@dataclass(frozen=True)
class Mutant:
    id: str
    path: str          # relative to the repository
    old: str           # must occur exactly once in the file
    new: str
    what: str
    subset: str        # key of SUBSETS


MUTANTS = (
    # ---- sitl/model.py: the compiled 6-DOF model
    Mutant("M01", "sitl/model.py", "xdot[7] = fx / m - (q * wb - r * vb)", "xdot[7] = fx / m",
           "omega x V dropped from the body-x force equation", "model"),
    Mutant("M02", "sitl/model.py", "b_t = c[K_K_CYC] * (lat - bb_term * muy)", "b_t = c[K_K_CYC] * (lat + bb_term * muy)",
           "lateral blowback sign", "model"),
    Mutant("M03", "sitl/model.py", "a_t = c[K_K_CYC] * (lon + bb_term * mux)", "a_t = c[K_K_CYC] * (lon - bb_term * mux)",
           "longitudinal blowback sign", "model"),
    Mutant("M04", "sitl/model.py", "om = c[K_OMEGA] - sgn * r", "om = c[K_OMEGA] + sgn * r",
           "rotor speed relative to the air: yaw rate added with the wrong sign (no yaw damping)", "model"),
    Mutant("M05", "sitl/model.py", "mx += h * ty + c[K_K_BETA] * bfl", "mx += h * ty - c[K_K_BETA] * bfl",
           "hub-spring roll moment sign", "model"),
    Mutant("M06", "sitl/model.py", "fax = -qd * c[K_S_X] * vrx * vmag", "fax = qd * c[K_S_X] * vrx * vmag",
           "fuselage x drag pushes along the air-relative velocity", "model"),
    Mutant("M07", "sitl/model.py", "xdot[4] = 0.5 * (qw * p + qy * r - qz * q)", "xdot[4] = 0.5 * (qw * p + qy * r + qz * q)",
           "quaternion kinematics: one cross term sign", "model"),
    Mutant("M08", "sitl/model.py", "xdot[10] = (mx - (q * r * (c[K_IZZ] - c[K_IYY]))) / c[K_IXX]",
           "xdot[10] = (mx + (q * r * (c[K_IZZ] - c[K_IYY]))) / c[K_IXX]",
           "Euler's equations: gyroscopic roll term sign", "model"),
    Mutant("M09", "sitl/model.py", "bterm = muz + c[K_K_INT] * lam_up * ((c[K_OMEGA] - r) / om)",
           "bterm = muz - c[K_K_INT] * lam_up * ((c[K_OMEGA] - r) / om)",
           "upper wake on the lower rotor with the wrong sign", "model"),
    Mutant("M10", "sitl/model.py", "out[2] = lat * c[K_CYC_UP]", "out[2] = lat",
           "upper lateral cyclic ignores cyclic_on_upper (the demonstrator's lower-only cyclic)", "model"),
    Mutant("M11", "sitl/model.py", "xdot[13 + 2 * i] = (-a + ab * bfl + fa) / c[K_TAU_F] - q",
           "xdot[13 + 2 * i] = (-a + ab * bfl + fa) / c[K_TAU_F] + q",
           "flapping: the pitch rate lags the disc the wrong way", "model"),
    Mutant("M12", "sitl/model.py", "fz += R[2, 2] * m * g", "fz += R[2, 2] * m * g * 0.99",
           "gravity 1 % weak in body z", "model"),
    # ---- autopilot/control: kernels, PID, allocation
    Mutant("C1", "autopilot/control/kernels.py", "ex = aw * px + ax * pw + ay * pz - az * py",
           "ex = aw * px + ax * pw - ay * pz + az * py",
           "attitude error q_p (x) q^-1 (world axes) in its x component", "control"),
    Mutant("C2", "autopilot/control/kernels.py", "eyaw = _wrap_pi(yaw_sp - yaw)", "eyaw = _wrap_pi(yaw - yaw_sp)",
           "baseline heading error sign", "control"),
    Mutant("C3", "autopilot/control/kernels.py", "if (upper and di < 0.0) or ((not upper) and di > 0.0):",
           "if (upper and di > 0.0) or ((not upper) and di < 0.0):",
           "vertical integrator held in the wrong direction at collective saturation", "control"),
    Mutant("C4", "autopilot/control/kernels.py", "        ls = ls * f\n", "        ls = min(max(ls, -lim), lim)\n",
           "cyclic saturation clips per axis (tilt direction not kept)", "control"),
    Mutant("C5", "autopilot/control/kernels.py",
           "al0 = pid_step(G, S, NL_PID_W, r0, dt, -w0 if G[NL_PID_W, G_DOM] != 0.0 else r0,",
           "al0 = pid_step(G, S, NL_PID_W, r0, dt, w0 if G[NL_PID_W, G_DOM] != 0.0 else r0,",
           "roll-rate derivative on +measurement (sign)", "control"),
    Mutant("C6", "autopilot/control/kernels.py", "di = G[i, G_KI] * dt * 0.5 * (error + S[i, S_EPREV])",
           "di = G[i, G_KI] * dt * error", "PID integral rectangular instead of trapezoidal", "control"),
    Mutant("C7", "autopilot/control/kernels.py", "integ += -math.expm1(-kaw * dt) * (S[i, S_OUT] - S[i, S_V])",
           "integ += -math.expm1(-kaw * dt) * (S[i, S_V] - S[i, S_OUT])", "back-calculation anti-windup sign",
           "control"),
    Mutant("C8", "autopilot/control/kernels.py", "a_y = -sy * a_n + cy * a_e", "a_y = sy * a_n + cy * a_e",
           "baseline NED -> heading frame rotation sign", "control"),
    Mutant("C9", "autopilot/control/kernels.py", "t0 = C[NL_JX] * al0 + (w1 * jw2 - w2 * jw1)",
           "t0 = C[NL_JX] * al0 - (w1 * jw2 - w2 * jw1)", "nonlinear controller's gyroscopic term sign (roll)",
           "control"),
    # ---- sitl/analysis
    Mutant("A1", "sitl/analysis/linearize.py", "d2 = cd(fun, z0, j, h / 2)", "d2 = cd(fun, z0, j, h / 3)",
           "Richardson step h/3 with the h/2 weights", "analysis"),
    Mutant("A2", "sitl/analysis/trim.py", "for i, sgn in ((0, 1.0), (1, -1.0)):", "for i, sgn in ((0, 1.0), (1, 1.0)):",
           "steady flapping: lower rotor's cross couplings with the upper rotor's sign", "analysis"),
    Mutant("A3", "autopilot/control/design/analysis.py", "& (k[:-1] == k[1:])", "",
           "gain margins: phase wraps counted as -180 deg crossings", "analysis"),
    Mutant("A4", "sitl/analysis/fit.py", "down = np.where(neg, 3.0, 0.75) * scale", "down = 0.75 * scale",
           "fit box lets a negative parameter's bound flip sign", "analysis"),
)


def _copy_tree(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache", "out", "*.png")
    for name in COPY:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore)
        else:
            shutil.copy2(src, dst / name)
    for extra in ("conftest.py", "pytest.ini", "setup.cfg"):
        if (ROOT / extra).exists():
            shutil.copy2(ROOT / extra, dst / extra)


def _run_tests(tree: Path, tests, cache: Path, timeout: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not slow", *tests]
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "killed", time.monotonic() - t0, "timeout"
    dt = time.monotonic() - t0
    tail = (p.stdout.strip().splitlines() or [""])[-1]
    if p.returncode == 0:
        return "passed", dt, tail
    if p.returncode == 1:
        return "failed", dt, tail
    return "error", dt, f"pytest exit {p.returncode}: {tail}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/mutation_probe.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", action="store_true", help="print the mutants and exit")
    ap.add_argument("--only", default=None, metavar="ID,ID", help="run these mutants only")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (a hang counts as killed)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated baseline runs")
    args = ap.parse_args(argv)
    mutants = list(MUTANTS)
    if args.only:
        want = {s.strip() for s in args.only.split(",")}
        unknown = want - {m.id for m in mutants}
        if unknown:
            print(f"error: unknown mutant(s) {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        mutants = [m for m in mutants if m.id in want]
    for m in mutants:   # every mutation must apply to the code as it is
        n = (ROOT / m.path).read_text().count(m.old)
        if n != 1:
            print(f"error: mutant {m.id}: its original text occurs {n} times in {m.path}", file=sys.stderr)
            return 2
    if args.list:
        for m in mutants:
            print(f"{m.id:4s} {m.path:38s} [{m.subset}] {m.what}")
        return 0
    with tempfile.TemporaryDirectory(prefix="mutation_probe_") as tmp:
        tree, cache = Path(tmp) / "tree", Path(tmp) / "numba_cache"
        tree.mkdir()
        _copy_tree(tree)
        if not args.no_baseline:
            for name in sorted({m.subset for m in mutants}):
                status, dt, tail = _run_tests(tree, SUBSETS[name], cache, args.timeout)
                print(f"baseline {name:9s} {status:8s} {dt:6.0f} s  {tail}", flush=True)
                if status != "passed":
                    print(f"error: the unmutated {name} subset does not pass", file=sys.stderr)
                    return 2
        results = []
        for k, m in enumerate(mutants):
            path = tree / m.path
            original = path.read_text()
            stat = path.stat()
            path.write_text(original.replace(m.old, m.new))
            # a distinct mtime per mutant: numba's cache index is keyed on the source file's stat
            os.utime(path, (stat.st_atime, stat.st_mtime + 1000.0 + k))
            try:
                status, dt, tail = _run_tests(tree, SUBSETS[m.subset], cache, args.timeout)
            finally:
                path.write_text(original)
                os.utime(path, (stat.st_atime, stat.st_mtime))
            verdict = {"failed": "killed", "passed": "SURVIVED"}.get(status, status)
            results.append((m, verdict))
            print(f"{m.id:4s} {verdict:8s} {dt:6.0f} s  {m.what}  ({tail})", flush=True)
    killed = sum(1 for _, v in results if v in ("killed", "error"))
    errors = sum(1 for _, v in results if v == "error")
    print(f"mutation_score {killed}/{len(results)}" + (f" ({errors} by a test error, not a failure)" if errors else ""))
    for m, v in results:
        if v == "SURVIVED":
            print(f"survivor {m.id} {m.path}: {m.what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
