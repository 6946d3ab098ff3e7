"""Model Exchange FMUs hosted as co-simulation slaves (gacpp/cosim/model_exchange.py).

The plant MeKnee (Model Exchange only, with one state event and periodic time events;
tests/third_party/README.md) is integrated by ModelExchangeFmu and compared with MeKneeCS, the
same equations exported as co-simulation with a fine internal solver (RK4 at 10 us, events
located to 1e-14 s). A fixed torque and phase sequence is used: the torques of a PD-controlled
walk of 1.5 s (the stance phase, then half a swing), recorded once on MeKneeCS and replayed into
every run.
"""

from __future__ import annotations

import ctypes
import logging
import math
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from third_party.build import build_plant

from gacpp.cosim import check, cloop, hosting, model_exchange
from gacpp.cosim.hosting import HostedFmu, extract_fmu
from gacpp.cosim.model_exchange import MAX_DERIVATIVE_EVALUATIONS, ModelExchangeFmu
from gacpp.errors import GacppError
from gacpp.toolchain import find_c_compiler

pytestmark = pytest.mark.skipif(find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")

H = 1e-3
N = 1500
T_SAMPLE = 0.0125


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("me")
    return {name: build_plant(name, out) for name in ("MeKnee", "MeKneeCS", "BothKnee")}


class Run:
    """One instance (a ModelExchangeFmu, or HostedFmu for a co-simulation FMU), variables by name."""

    def __init__(self, path, host=ModelExchangeFmu, name="p", **kw):
        self.md = read_model_description(str(path))
        self.unzip = extract_fmu(path)
        self.host = host(self.md, self.unzip, name, **kw)
        self.f = self.host.fmu
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = _Collect()  # every message the host logs (``messages`` keeps the last 50)
        _LOGGER.addHandler(self.log)
        self._level = _LOGGER.level
        _LOGGER.setLevel(logging.DEBUG)

    def start(self, **params):
        self.f.setupExperiment(startTime=0.0)
        for name, value in params.items():
            self.f.setReal([self.vr[name]], [value])
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        return self

    def row(self):
        th, om, ths = self.f.getReal([self.vr["theta"], self.vr["omega"], self.vr["theta_sampled"]])
        mode, samples = self.f.getInteger([self.vr["friction_mode"], self.vr["samples"]])
        return th, om, ths, mode, samples

    def replay(self, torques, stances):
        """Rows (theta, omega, theta_sampled, friction_mode, samples) at t_0 .. t_N."""
        rows = [self.row()]
        for k, (u, st) in enumerate(zip(torques, stances)):
            self.f.setReal([self.vr["tau"]], [u])
            self.f.setBoolean([self.vr["stance"]], [st])
            self.f.doStep(k * H, H)
            rows.append(self.row())
        return np.array(rows)

    def close(self):
        _LOGGER.removeHandler(self.log)
        _LOGGER.setLevel(self._level)
        self.host.free()
        shutil.rmtree(self.unzip, ignore_errors=True)


_LOGGER = logging.getLogger("gacpp.cosim.model_exchange")


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.texts = []

    def emit(self, record):
        self.texts.append(record.getMessage().split("]: ", 1)[-1])


def _stance(k):
    return math.fmod(k * H, 2.0) < 1.0


@pytest.fixture(scope="module")
def sequence(built):
    """The fixed torque and phase sequence: a PD-controlled walk on MeKneeCS, recorded."""
    r = Run(built["MeKneeCS"], HostedFmu).start()
    torques, stances = [], []
    try:
        for k in range(N):
            th, om = r.f.getReal([r.vr["theta"], r.vr["omega"]])
            st = _stance(k)
            ref = math.radians(10.0 + 20.0 * math.sin(2 * math.pi * k * H))
            mgl = 70.5 * 9.81 * 0.457 if st else -(11.0 * 9.81 * 0.237)
            u = 400.0 * (ref - th) - 8.0 * om - mgl * math.sin(th)
            torques.append(u)
            stances.append(st)
            r.f.setReal([r.vr["tau"]], [u])
            r.f.setBoolean([r.vr["stance"]], [st])
            r.f.doStep(k * H, H)
    finally:
        r.close()
    return torques, stances


@pytest.fixture(scope="module")
def reference(built, sequence):
    r = Run(built["MeKneeCS"], HostedFmu).start()
    try:
        return r.replay(*sequence)
    finally:
        r.close()


def _me_run(built, sequence, **kw):
    r = Run(built["MeKnee"], **kw).start()
    try:
        rows = r.replay(*sequence)
        return rows, r.log.texts
    finally:
        r.close()


def _event_times(messages, kind):
    return [float(m.split("t = ")[1].split(" s")[0]) for m in messages if m.startswith(f"{kind} event at t = ")]


# ------------------------------------------------------------------------------------------------
def test_the_sequence_walks_through_every_kind_of_event(reference):
    modes = reference[:, 3]
    assert np.count_nonzero(np.diff(modes)) >= 3  # the friction's sign follows the knee's reversals
    assert reference[-1, 4] == math.floor(N * H / T_SAMPLE) + 1  # samples at 0, 12.5 ms, ... 1.5 s
    assert np.ptp(reference[:, 0]) > 0.5  # the knee moves (rad)


#: tolerances (rad, rad/s) about 5 times the measured differences. The replay is open loop, and the stance
#: phase is unstable (e^(4.1 t)), so the solver's local errors (CVode: about 1e-8 rad per 1-ms step at
#: rtol 1e-6, restarted every step because the torque jumps) grow about 60 times by t = 1 s.
@pytest.mark.parametrize("kw,tol_theta,tol_omega", [
    ({"fixed_step": 1e-5}, 1e-11, 1e-9),   # RK4 at MeKneeCS's own step: measured 4e-14 rad, 3e-12 rad/s
    ({"fixed_step": 1e-4}, 1e-7, 1e-4),    # 8e-9 rad, 8e-6 rad/s
    ({"rtol": 1e-8}, 1e-4, 5e-4),          # 1.3e-5 rad, 6e-5 rad/s
    ({}, 2e-3, 1e-2),                      # CVode at its default rtol 1e-6: 3.2e-4 rad, 1.5e-3 rad/s
])
def test_model_exchange_equals_the_co_simulation_twin(built, sequence, reference, kw, tol_theta, tol_omega):
    rows, messages = _me_run(built, sequence, **kw)
    assert np.max(np.abs(rows[:, 0] - reference[:, 0])) < tol_theta
    assert np.max(np.abs(rows[:, 1] - reference[:, 1])) < tol_omega
    assert np.max(np.abs(rows[:, 2] - reference[:, 2])) < tol_theta  # sampled at the same instants
    assert np.array_equal(rows[:, 3], reference[:, 3])  # the friction switched in the same steps
    assert np.array_equal(rows[:, 4], reference[:, 4])  # as many samples, in the same steps


def test_events_happen_at_their_times(built, sequence, reference):
    """Time events exactly at k T_sample (MeKnee logs the time of each event). State events where
    the indicator omega +- w_eps crosses zero: the knee's velocity at each logged switch is
    -+w_eps to 1e-7 rad/s (RK4's bisection and CVode's root finding), and each switch lies in the
    step in which MeKneeCS switched."""
    for kw in ({"fixed_step": 1e-5}, {"fixed_step": 1e-4}, {"rtol": 1e-8}, {}):
        _, messages = _me_run(built, sequence, **kw)
        times = _event_times(messages, "time")
        assert times == [k * T_SAMPLE for k in range(len(times))], kw  # the first at t = 0 (initial)
        assert times[-1] == pytest.approx(N * H)
        switches = [(float(t), float(w), int(mode)) for t, w, mode in re.findall(
            r"state event at t = (\S+) s: omega = (\S+) rad/s, friction_mode = (-?\d)", "\n".join(messages))]
        switched = np.nonzero(np.diff(reference[:, 3]))[0]  # step k: the mode changed in (t_k, t_k + h]
        assert [math.floor(t / H) for t, _, _ in switches] == list(switched), kw
        for _, omega, mode in switches:  # mode -1: omega fell through -w_eps; +1: rose through +w_eps
            # 1e-7 rad/s: located to 1e-12 s where the knee accelerates at up to 1e4 rad/s2 (just after toe off)
            assert abs(omega + 1e-3 * (1 if mode < 0 else -1)) < 1e-7, (kw, omega, mode)


def test_reset_repeats_a_run(built, sequence):
    for kw in ({}, {"fixed_step": 1e-4}):
        r = Run(built["MeKnee"], **kw).start()
        try:
            first = r.replay(sequence[0][:400], sequence[1][:400])
            r.f.terminate()
            r.f.reset()
            r.start()
            second = r.replay(sequence[0][:400], sequence[1][:400])
            assert np.array_equal(first, second)
        finally:
            r.close()


def test_illegal_calls_are_refused_with_a_reason(built):
    """Each illegal call on a fresh instance: fmi2Error with the reason last in ``messages``; the
    instance is then in the error state, which only reset leaves."""
    theta = None

    def fresh(initialised=True):
        r = Run(built["MeKnee"])
        return r.start() if initialised else r

    cases = [
        (False, lambda r: r.f.getReal([r.vr["theta"]]), "a get before initialisation"),
        (False, lambda r: r.f.doStep(0.0, H), "not allowed in the instantiated"),
        (True, lambda r: r.f.doStep(0.0, 0.0), "must be > 0"),
        (True, lambda r: r.f.doStep(0.0, -H), "must be > 0"),
        (True, lambda r: r.f.doStep(math.nan, H), "must be finite"),
        (True, lambda r: r.f.doStep(0.0, math.inf), "must be finite"),
        (True, lambda r: (r.f.doStep(0.0, H), r.f.doStep(5 * H, H)), "does not continue the last one"),
        (True, lambda r: r.f.setReal([r.vr["theta"]], [1.0]), "not an input or a parameter"),  # MeKnee's own
        (True, lambda r: r.f.setReal([r.vr["J_stance"]], [1.0]), "fixed parameter"),
        (True, lambda r: (r.f.doStep(0.0, H), r.f.terminate(), r.f.doStep(H, H)), "not allowed in the terminated"),
    ]
    for initialised, call, reason in cases:
        r = fresh(initialised)
        try:
            with pytest.raises(FMICallException) as exc:
                call(r)
            assert exc.value.status == 3 and reason in r.host.last_message(), (reason, r.host.last_message())
            if initialised:
                with pytest.raises(FMICallException):
                    r.f.doStep(0.0, H)
                assert "error state" in r.host.last_message()
                r.f.reset()
                r.start()
                r.f.doStep(0.0, H)
                theta = r.f.getReal([r.vr["theta"]])[0] if theta is None else theta
                assert r.f.getReal([r.vr["theta"]])[0] == theta  # a fresh run after reset
        finally:
            r.close()


def test_terminate_simulation_and_the_work_bound_end_the_step_with_a_reason(built):
    for kw in ({}, {"fixed_step": 1e-4}):
        r = Run(built["MeKnee"], **kw).start(theta_limit=0.2)
        try:
            r.f.setReal([r.vr["tau"]], [20.0])
            with pytest.raises(FMICallException) as exc:
                for k in range(1000):
                    r.f.doStep(k * H, H)
            assert exc.value.status == 3 and "terminateSimulation" in r.host.last_message()
            assert abs(r.f.getReal([r.vr["theta"]])[0]) > 0.2
        finally:
            r.close()
    r = Run(built["MeKnee"], fixed_step=1e-9).start()
    try:
        with pytest.raises(FMICallException):
            r.f.doStep(0.0, H)
        assert f"more than {MAX_DERIVATIVE_EVALUATIONS // 4} RK4 steps" in r.host.last_message()
    finally:
        r.close()


def test_two_instances_do_not_share_state(built, sequence):
    torques, stances = sequence
    other = [0.5 * u for u in torques]
    alone_a = Run(built["MeKnee"]).start()
    alone_b = Run(built["MeKnee"]).start()
    try:
        ra, rb = alone_a.replay(torques[:300], stances[:300]), alone_b.replay(other[:300], stances[:300])
    finally:
        alone_a.close()
        alone_b.close()
    a, b = Run(built["MeKnee"], name="a").start(), Run(built["MeKnee"], name="b").start()
    try:
        rows_a, rows_b = [a.row()], [b.row()]
        for k in range(300):
            for run, u in ((a, torques[k]), (b, other[k])):
                run.f.setReal([run.vr["tau"]], [u])
                run.f.setBoolean([run.vr["stance"]], [stances[k]])
                run.f.doStep(k * H, H)
            rows_a.append(a.row())
            rows_b.append(b.row())
        assert np.array_equal(np.array(rows_a), ra) and np.array_equal(np.array(rows_b), rb)
        assert not np.array_equal(ra, rb)
        # one instance's functions refuse the other's handle
        buf = (ctypes.c_double * 1)()
        assert a.host.dll.fmi2GetReal(b.host.c, (ctypes.c_uint * 1)(a.vr["theta"]), 1, buf) == 3
        assert "not a live instance" in a.host.last_message()
    finally:
        a.close()
        b.close()


def test_the_master_s_c_loop_steps_it_by_address(built, sequence):
    """gacpp_cosim_steps (gacpp/cosim/csrc/cosim_steps.c) calls the hosted functions through
    their addresses: the same numbers as the calls from Python."""
    lib = cloop.load()
    if lib is None:
        pytest.skip("the master's C loop is not available")
    torques, stances = sequence
    r = Run(built["MeKnee"]).start()
    try:
        dll, c = r.host.dll, r.host.c
        vr_in = (ctypes.c_uint * 1)(r.vr["tau"])
        vr_st = (ctypes.c_uint * 1)(r.vr["stance"])
        vr_out = (ctypes.c_uint * 2)(r.vr["theta"], r.vr["omega"])
        tau, st, out = (ctypes.c_double * 1)(), (ctypes.c_int * 1)(), (ctypes.c_double * 2)()
        src_tau, src_st = (ctypes.c_void_p * 1)(ctypes.addressof(tau)), (ctypes.c_void_p * 1)(ctypes.addressof(st))
        last_tau, last_st = (ctypes.c_double * 1)(), (ctypes.c_int * 1)()
        program = [(cloop.OP_SET, cloop.KIND_REAL, dll.fmi2SetReal, vr_in, 1, tau, src_tau, last_tau),
                   (cloop.OP_SET, cloop.KIND_INT, dll.fmi2SetBoolean, vr_st, 1, st, src_st, last_st),
                   (cloop.OP_STEP, 0, dll.fmi2DoStep, None, 0, None, None, None),
                   (cloop.OP_GET, cloop.KIND_REAL, dll.fmi2GetReal, vr_out, 2, out, None, None)]
        ops = (cloop.GacppOp * len(program))()
        for o, (op, kind, fn, vr, n, buf, src, last) in zip(ops, program):
            o.op, o.kind, o.fn, o.c = op, kind, ctypes.cast(fn, ctypes.c_void_p).value, c
            if vr is not None:
                o.vr, o.n, o.buf = ctypes.addressof(vr), n, ctypes.addressof(buf)
            if src is not None:
                o.src, o.last = ctypes.addressof(src), ctypes.addressof(last)
        rec = cloop.GacppRecord(0, None, None, None, 0, 0)
        k_failed, op_failed, status = ctypes.c_long(), ctypes.c_size_t(), ctypes.c_int()
        from_c = []
        for k in range(400):
            tau[0], st[0] = torques[k], int(stances[k])
            why = lib.gacpp_cosim_steps(ops, 4, ctypes.byref(rec), k, k + 1, H, ctypes.byref(k_failed),
                                        ctypes.byref(op_failed), ctypes.byref(status))
            assert why == cloop.STOP_NONE, r.host.last_message()
            from_c.append(tuple(out))
    finally:
        r.close()
    p = Run(built["MeKnee"]).start()
    try:
        from_python = p.replay(torques[:400], stances[:400])[1:, :2]
    finally:
        p.close()
    assert np.array_equal(np.array(from_c), from_python)


def test_gacpp_check_s_runtime_checks_pass_through_it(built, monkeypatch, capsys):
    """BothKnee's Model Exchange interface, hosted, passes the runtime checks of ``gacpp check``
    (check._RuntimeChecks drives ``fmu`` like an FMU2Slave)."""
    md = read_model_description(str(built["BothKnee"]))
    unzip = extract_fmu(built["BothKnee"])
    try:
        runtime = check._RuntimeChecks(md, unzip, {"interface": "me"})
        assert runtime.sequence()
        runtime.illegal_calls()
        runtime.finite_outputs()
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("CHECK ")]
    assert len(lines) == 3 and all('"ok": true' in line for line in lines), lines


def test_a_failure_inside_a_callback_never_crashes_the_process(built):
    """Each called from C by address: an exception in the host's code; a call after free; an
    exception in CVode's right-hand side (the Python loops); an FMI call failing inside CVode's
    right-hand side (the compiled loops). Each is an error status with its reason, and the
    process exits with 0."""
    script = textwrap.dedent(f"""
        import ctypes, shutil
        from fmpy import read_model_description
        from gacpp.cosim import model_exchange
        from gacpp.cosim.hosting import extract_fmu
        from gacpp.cosim.model_exchange import ModelExchangeFmu

        path = {str(built["MeKnee"])!r}
        md = read_model_description(path)
        unzip = extract_fmu(path)
        do_step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)

        def started(name):
            m = ModelExchangeFmu(md, unzip, name)
            m.fmu.setupExperiment(startTime=0.0)
            m.fmu.enterInitializationMode()
            m.fmu.exitInitializationMode()
            return m, do_step(ctypes.cast(m.dll.fmi2DoStep, ctypes.c_void_p).value)

        def boom(*args):
            raise RuntimeError("injected")

        class Broken:
            def __getattr__(self, name):
                raise RuntimeError("injected in " + name)

        compiled = model_exchange.steps_library() is not None
        m, step = started("a")
        m._advance = boom
        print("host", step(m.c, 0.0, 1e-3, 1), m.last_message())
        m.free()
        print("freed", step(m.c, 0.0, 1e-3, 1), m.last_message())
        if compiled:
            m, step = started("b")
            m._me.get_dx = ctypes.cast(m._model.dll.fmi2CancelStep, ctypes.c_void_p).value  # returns fmi2Error
            print("c-rhs", step(m.c, 0.0, 1e-3, 1), m.last_message())
            m.free()
        model_exchange.steps_library = lambda: None
        m, step = started("c")
        m._raw = Broken()
        print("py-rhs", step(m.c, 0.0, 1e-3, 1), m.last_message())
        m.free()
        shutil.rmtree(unzip)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    out = {line.split(" ", 1)[0]: line.split(" ", 1)[1] for line in proc.stdout.splitlines()}
    assert out["host"].startswith("3 ") and "internal error of the host: RuntimeError: injected" in out["host"]
    assert out["freed"].startswith("3 ") and "not a live instance" in out["freed"]
    assert out["py-rhs"].startswith("3 ") and "CVode failed" in out["py-rhs"], out["py-rhs"]
    assert "RuntimeError: injected in fmi2SetTime" in out["py-rhs"]
    if "c-rhs" in out:
        assert out["c-rhs"].startswith("3 ") and "CVode failed" in out["c-rhs"], out["c-rhs"]
        assert "returned fmi2Error: fmi2CancelStep is not supported" in out["c-rhs"]
    assert "Exception ignored" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("kw", [{}, {"fixed_step": 1e-4}])
def test_the_compiled_loops_and_the_python_loops_agree_bit_for_bit(built, sequence, monkeypatch, kw):
    """csrc/me_steps.c and the host's Python fallback make the same calls with the same arithmetic."""
    if model_exchange.steps_library() is None:
        pytest.skip("the compiled Model Exchange loops are not available")
    compiled, _ = _me_run(built, sequence, **kw)
    monkeypatch.setattr(model_exchange, "steps_library", lambda: None)
    python, _ = _me_run(built, sequence, **kw)
    assert np.array_equal(compiled, python)


def test_both_knee_hosted_through_its_model_exchange_interface_equals_its_co_simulation(built, sequence):
    """BothKnee has both interfaces in one binary; its co-simulation solver is RK4 at h / 20. The
    host's RK4 at the same sub-step reproduces it (to rounding: the last sub-step of each
    communication step is computed as t + h - t), an independent check of the host's RK4."""
    torques, stances = sequence
    rows = {}
    for kind, host, kw in (("me", ModelExchangeFmu, {"fixed_step": H / 20}), ("cs", HostedFmu, {})):
        md = read_model_description(str(built["BothKnee"]))
        unzip = extract_fmu(built["BothKnee"])
        h = host(md, unzip, kind, **kw)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f = h.fmu
        try:
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            out = []
            for k in range(N):
                f.setReal([vr["torque.tau"]], [torques[k]])
                f.setBoolean([vr["phase.stance"]], [stances[k]])
                f.doStep(k * H, H)
                out.append(f.getReal([vr["inertia.phi"], vr["inertia.w"], vr["inertia.a"]]))
            rows[kind] = np.array(out)
        finally:
            h.free()
            shutil.rmtree(unzip, ignore_errors=True)
    # measured: 3e-14 rad, 6e-13 rad/s, 5e-10 rad/s2 (the acceleration reaches 1e4 rad/s2)
    assert np.max(np.abs(rows["me"][:, 0] - rows["cs"][:, 0])) < 1e-12
    assert np.max(np.abs(rows["me"][:, 1] - rows["cs"][:, 1])) < 1e-10
    assert np.max(np.abs(rows["me"][:, 2] - rows["cs"][:, 2])) < 1e-7


def test_a_discrete_input_waits_for_the_next_step_and_an_unchanged_one_makes_no_event(built):
    """stance set while running is applied in event mode at the next step's start (MeKnee
    refuses it in continuous-time mode); a get reads it back as set before that."""
    r = Run(built["MeKnee"], fixed_step=1e-4).start()
    try:
        st, accel = r.vr["stance"], r.vr["der(omega)"]
        r.f.setBoolean([st], [True])  # what the instance holds already
        r.f.doStep(0.0, H)
        assert r.host.events == 0
        stance_accel = r.f.getReal([accel])[0]  # the body's weight flexes the knee: > 0
        r.f.setBoolean([st], [False])
        assert r.f.getBoolean([st]) == [False] and r.f.getReal([accel])[0] == stance_accel  # not applied yet
        r.f.doStep(H, H)
        assert r.host.events >= 1 and r.f.getBoolean([st]) == [False]
        assert stance_accel > 0 > r.f.getReal([accel])[0]  # swing: the shank's weight extends it
        r.f.doStep(2 * H, H)
        assert r.host.events == 0  # the knee swings back without reversing in this step
        r.f.setBoolean([st], [True])
        r.f.setBoolean([st], [False])  # set back before the step: nothing to apply
        r.f.doStep(3 * H, H)
        assert r.host.events == 0
    finally:
        r.close()


@pytest.mark.parametrize("kw,latest", [({"fixed_step": 1e-4}, 0.0106), ({}, 0.011)])
def test_a_step_event_is_taken_where_the_fmu_asks_for_it(built, kw, latest):
    """MeKnee's fmi2CompletedIntegratorStep asks for one event at the first completed step at or
    after t_step_event: after an RK4 sub-step (every 0.1 ms) or after CVode's return (the step's end)."""
    r = Run(built["MeKnee"], **kw).start(t_step_event=0.0105)
    try:
        events, hold = [], 70.5 * 9.81 * 0.457 * math.sin(math.radians(5.0))
        for k in range(15):
            r.f.setReal([r.vr["tau"]], [hold])  # the knee stays near 5 deg: no friction switch
            r.f.doStep(k * H, H)
            events.append((r.host.events, r.f.getInteger([r.vr["step_events"]])[0]))
        assert [n for _, n in events] == [0] * 10 + [1] * 5  # taken in the step (10 ms, 11 ms]
        assert events[10][0] == 1 and events[12][0] == 1  # that one, and the sample at 12.5 ms
        when = _event_times(r.log.texts, "step")
        assert len(when) == 1 and 0.0105 - 1e-12 <= when[0] <= latest + 1e-12
    finally:
        r.close()


def test_a_compiled_loop_that_cannot_be_had_is_refused_before_instantiating(built, monkeypatch):
    """GACPP_MASTER_LOOP=c with no compiler: a GacppError naming the variable and the compiler,
    raised before fmi2Instantiate (no instance, no log callback left behind)."""
    monkeypatch.setenv("GACPP_MASTER_LOOP", "c")
    monkeypatch.setattr(model_exchange, "_steps_loaded", {"lib": None, "why": "no C compiler: neither `cc` nor "
                                                                              "`gcc` is on PATH"})
    instantiated = []
    monkeypatch.setattr(model_exchange.FMU2Model, "instantiate", lambda self, **kw: instantiated.append(self))
    md = read_model_description(str(built["MeKnee"]))
    unzip = extract_fmu(built["MeKnee"])
    targets = dict(hosting._LOG_TARGETS)
    try:
        with pytest.raises(GacppError, match=r"^GACPP_MASTER_LOOP=c but the compiled Model Exchange loops are "
                                             r"unavailable: no C compiler: neither `cc` nor `gcc` is on PATH"):
            ModelExchangeFmu(md, unzip, "p")
    finally:
        shutil.rmtree(unzip, ignore_errors=True)
    assert instantiated == [] and hosting._LOG_TARGETS == targets


@pytest.mark.parametrize("kw", [{}, {"fixed_step": 1e-4}])
def test_a_mixed_real_block_restarts_the_solver_and_refuses_a_non_finite_value(built, sequence, kw):
    """A Real block holding a discrete input and the continuous tau: tau's jump restarts CVode
    as when tau is set alone (the same trajectory, bit for bit), and a non-finite value anywhere
    in the block is refused by the host before anything is set."""
    torques, stances = sequence
    alone = Run(built["MeKnee"], **kw).start()
    mixed = Run(built["MeKnee"], **kw)
    tau_c = next(v for v in mixed.md.modelVariables if v.name == "tau_c")
    tau_c.causality, tau_c.variability = "input", "discrete"  # a discrete Real input, as the host sees it
    mixed.host.free()
    mixed.host = ModelExchangeFmu(mixed.md, mixed.unzip, "mixed", **kw)
    mixed.f = mixed.host.fmu
    mixed.start()
    try:
        held = mixed.f.getReal([mixed.vr["tau_c"]])[0]
        rows = {"alone": [], "mixed": []}
        for k in range(300):
            alone.f.setReal([alone.vr["tau"]], [torques[k]])
            mixed.f.setReal([mixed.vr["tau_c"], mixed.vr["tau"]], [held, torques[k]])
            for name, r in (("alone", alone), ("mixed", mixed)):
                r.f.setBoolean([r.vr["stance"]], [stances[k]])
                r.f.doStep(k * H, H)
                rows[name].append(r.row())
        assert rows["mixed"] == rows["alone"]
        for values in ([held, math.nan], [math.inf, 1.0]):
            mixed.f.reset()  # out of the error state of the refusal before
            mixed.start()
            with pytest.raises(FMICallException):
                mixed.f.setReal([mixed.vr["tau_c"], mixed.vr["tau"]], values)
            assert re.fullmatch(r"fmi2SetReal: value reference \d+: (nan|inf) is not finite", mixed.host.last_message())
    finally:
        alone.close()
        mixed.close()
