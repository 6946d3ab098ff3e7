"""The CanopenDrive FMU (fmu_src/gacpp_drive_fmu.py) in the plant role, driven through fmpy
(tests/support.py, FmuHost) and in the master against the controller and plant FMUs, with the
drive emulated in the process or in a separate process. The adapter and the emulator themselves:
tests/test_drive.py."""

from __future__ import annotations

import math
import re
import zipfile

import numpy as np
import pytest
from can.interfaces.virtual import channels as virtual_channels
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from support import FmuHost
from test_drive import RES, S, _emulator_process, _eventually, _port, _stop

from gacpp.cosim.binding import check_role
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.master import CoSimulation, FmuError
from gacpp.drive import EmulatedDrive, EmulatorConfig, open_bus
from gacpp.fmu.registry import PYTHON_FMUS, build_python_fmu

pytestmark = pytest.mark.integration

H = 1e-3  # the drive FMU's step size [s]


# ============================================================================================
# integration: the CanopenDrive FMU
# ============================================================================================

@pytest.fixture(scope="module")
def drive_fmu(tmp_path_factory, project_fmus):
    # built after the project FMUs: the session fixture imports fmu_src from the source tree first

    spec = next(f for f in PYTHON_FMUS if f.model == "CanopenDrive")
    return build_python_fmu(spec, tmp_path_factory.mktemp("drive"))


def _roles(p, plant=None):
    return {"controller": p["GacppController"], "plant": plant or p["ExoKneePlant"], "pattern": p["GaitPattern"]}


def test_drive_fmu_validates_fills_the_plant_role_and_is_documented(drive_fmu):
    assert validate_fmu(str(drive_fmu)) == []
    md = read_model_description(str(drive_fmu))
    assert md.modelName == "CanopenDrive" and check_role(md, "plant") == []
    names = {v.name: v for v in md.modelVariables}
    for name, causality, typ in (("tau", "input", "Real"), ("stance", "input", "Boolean"),
                                 ("fault_reset", "input", "Boolean"), ("theta", "output", "Real"),
                                 ("omega", "output", "Real"), ("tau_applied", "output", "Real"),
                                 ("fault", "output", "Boolean"), ("error_code", "output", "Integer"),
                                 ("comm_ok", "output", "Boolean")):
        assert (names[name].causality, names[name].type) == (causality, typ), name
    for p in ("interface", "channel", "bitrate", "node_id", "object_dictionary", "position_resolution",
              "velocity_resolution", "rated_torque", "max_torque", "sync_period", "tpdo_timeout", "allowed_misses",
              "emulate"):
        assert names[p].causality == "parameter", p
    assert float(md.defaultExperiment.stepSize) == 1e-3
    with zipfile.ZipFile(drive_fmu) as z:
        files = z.namelist()
        doc = z.read("documentation/index.html").decode()
    assert "resources/gacpp/drive/od/knee_drive.eds" in files and "resources/gacpp/plants/knee.py" in files
    for v in md.modelVariables:
        assert v.description and f"`{v.name}`" in doc, v.name


@pytest.mark.parametrize("scenario, sets", [
    ("walkon", ["plant.seed=2"]),
    ("ideal", ["plant.quantization=1", "plant.emulator_options=encoder_counts=524288"]),
    ("backlash", ["plant.friction=1"]),  # every scenario and switch of the plant FMU reaches the drive's plant
])
def test_controller_with_drive_fmu_equals_controller_with_plant_fmu(project_fmus, drive_fmu, scenario, sets):
    plant_sets = [s.replace("plant.emulator_options=", "plant.") for s in sets]
    ref = run_cosimulation(mode="gacpp", scenario=scenario, duration=2.0, fmus=_roles(project_fmus), sets=plant_sets)
    res = run_cosimulation(mode="gacpp", scenario=scenario, duration=2.0, fmus=_roles(project_fmus, drive_fmu),
                           sets=sets)
    assert "error" not in res.summary, res.summary.get("error")
    assert len(res.data["time"]) == len(ref.data["time"]) == 2000
    # the drive's increments (2**19 per revolution) hold the plant encoder's counts exactly
    assert np.array_equal(res.data["theta"], ref.data["theta"])
    assert np.array_equal(res.data["tau"], ref.data["tau"])
    assert np.max(np.abs(res.data["omega"] - ref.data["omega"])) <= 0.5 * RES
    assert np.max(np.abs(res.data["tau_applied"] - ref.data["tau_applied"])) <= 0.5 * 4e-3 + 1e-12
    assert res.data["comm_ok"].all() and res.data["enabled"].all() and not res.data["fault"].any()


def test_drive_fmu_fault_is_an_error_with_the_code_and_only_the_explicit_input_resets(drive_fmu):
    h = FmuHost(drive_fmu, "drive")
    try:
        h.init(scenario=0, emulator_options="fault_at=0.01; fault_code=0x2310")
        statuses = []
        for k in range(10):
            h.set("tau", 4.0)
            statuses.append(h.step(k * 1e-3, H))
        assert statuses == [0] * 10 and h.get("tau_applied") == 4.0 and h.get("enabled")
        assert h.step(0.010, H) == 3  # fmi2Error in the step where the fault appears
        assert h.get("fault") and h.get("error_code") == 0x2310 and h.get("tau_applied") == 0.0
        assert any(s == 3 and "0x2310 (continuous over-current)" in m for s, _, m in h.logs)
        for k in range(11, 40):  # the instance stays usable; the fault stays latched
            assert h.step(k * 1e-3, H) == 0
            assert h.get("fault") and h.get("tau_applied") == 0.0 and not h.get("enabled")
        h.set("fault_reset", True)
        for k in range(40, 50):
            assert h.step(k * 1e-3, H) == 0
        assert not h.get("fault") and h.get("error_code") == 0 and h.get("enabled") and h.get("tau_applied") == 4.0
    finally:
        h.close(terminate=True)


def test_drive_fmu_silent_drive_holds_then_errors(drive_fmu):
    h = FmuHost(drive_fmu, "drive")
    try:
        h.init(scenario=0, tpdo_timeout=0.005, allowed_misses=2, emulator_options="silent_at=0.005")
        for k in range(5):
            h.set("tau", 3.0)
            assert h.step(k * 1e-3, H) == 0
        theta = h.get("theta")
        statuses = [h.step(k * 1e-3, H) for k in range(5, 10)]
        assert statuses == [1, 1, 3, 0, 0]  # warnings while allowed, then one fmi2Error
        assert not h.get("comm_ok") and h.get("theta") == theta and h.get("missed") == 5 and not h.get("enabled")
    finally:
        h.close(terminate=True)


def test_drive_fmu_without_a_drive_fails_initialisation_naming_node_and_channel(project_fmus, drive_fmu):
    params = {"plant": {"emulate": False, "channel": "nobody-home", "node_id": 9, "boot_timeout": 0.1,
                        "sdo_timeout": 0.05}}
    cosim = CoSimulation(_roles(project_fmus, drive_fmu), params)
    with pytest.raises(FmuError, match=r"no CANopen drive answered as node 9 on interface 'virtual' channel "
                                       r"'nobody-home'"):
        cosim.run(0.1)


def test_drive_fmu_state_restores_bit_for_bit(drive_fmu):
    h = FmuHost(drive_fmu, "drive")
    try:
        h.init(scenario=1, seed=4)
        for k in range(300):
            h.set("tau", 10.0 * math.sin(0.02 * k))
            h.set("stance", k % 400 < 200)
            h.step(k * 1e-3, H)
        state = h.fmu.getFMUState()

        def run():
            out = []
            for k in range(300, 500):
                h.set("tau", 5.0)
                assert h.step(k * 1e-3, H) == 0
                out.append((h.get("theta"), h.get("omega"), h.get("tau_applied")))
            return out

        first = run()
        h.fmu.setFMUState(state)
        assert run() == first
        h.fmu.freeFMUState(state)
    finally:
        h.close(terminate=True)


def test_two_process_emulator_runs_the_walking_loop(project_fmus, drive_fmu):
    channel = f"239.74.163.2:{_port()}"
    proc, _ = _emulator_process("--channel", channel, "--scenario", "walkon", "--set", "seed=1")
    try:
        res = run_cosimulation(mode="gacpp", scenario="walkon", duration=2.0, fmus=_roles(project_fmus, drive_fmu),
                               sets=["plant.emulate=false", "plant.interface=udp_multicast", f"plant.channel={channel}",
                                     "plant.pacing=lockstep", "plant.tpdo_timeout=1.0"])  # no stall is a miss
    finally:
        code, out, err = _stop(proc)
    assert code == 0, err
    assert "error" not in res.summary, res.summary.get("error")
    ref = run_cosimulation(mode="gacpp", scenario="walkon", duration=2.0, fmus=_roles(project_fmus),
                           sets=["plant.seed=1"])
    assert np.array_equal(res.data["theta"], ref.data["theta"])
    assert res.summary["stable"] and res.data["comm_ok"].all()
    assert "2000 SYNCs, plant time 2.000000 s" in out


def test_drive_fmu_on_a_drive_elsewhere_fault_at_start_and_refused_input(drive_fmu):
    """The FMU as a client (emulate = false) of a drive this test owns on the process's virtual bus."""
    channel = f"test-drive-{_port()}"
    emu = EmulatedDrive(open_bus("virtual", channel), 3, config=EmulatorConfig(scenario="ideal")).start()
    try:
        emu.inject_fault(0x5441)
        h = FmuHost(drive_fmu, "drive")
        with pytest.raises(FMICallException):
            h.init(emulate=False, channel=channel, node_id=3, pacing=1, sdo_timeout=2.0)  # a loaded machine stalls
        assert any("in fault 0x5441 (safe torque off input active)" in m and "fault_reset = true" in m
                   for _, _, m in h.logs)
        assert emu.state is S.FAULT  # the adapter did not reset it
        assert len(virtual_channels[channel]) == 1  # the failed instance let go of the bus: only the emulator is on it
        h.close()
        h = FmuHost(drive_fmu, "drive")
        h.set("fault_reset", True)  # explicit, at the start
        h.init(emulate=False, channel=channel, node_id=3, pacing=1, sdo_timeout=2.0)
        assert emu.state is S.OPERATION_ENABLED
        for k in range(5):
            h.set("tau", 2.0)
            assert h.step(k * 1e-3, H) == 0
        assert emu.plant.tau_command == 2.0
        with pytest.raises(FMICallException):  # a refused input puts the instance in the error state ...
            h.set("tau", float("nan"))
        assert emu.state is S.READY_TO_SWITCH_ON  # ... and the drive is shut down at once
        assert _eventually(lambda: emu.nmt_state == 127)
        h.close()
    finally:
        emu.close()


def test_drive_fmu_reset_repeats_the_run(drive_fmu):
    h = FmuHost(drive_fmu, "drive")
    try:
        runs = []
        for i in range(2):
            if i:
                h.fmu.reset()
            h.init(scenario=1, seed=7)
            out = []
            for k in range(200):
                h.set("tau", 8.0 * math.cos(0.01 * k))
                assert h.step(k * 1e-3, H) == 0
                out.append(h.get("theta"))
            runs.append(out)
        assert runs[0] == runs[1]
    finally:
        h.close(terminate=True)


@pytest.mark.parametrize("params, message", [
    ({"emulator_options": "seed=3"}, r"\['seed'\] have parameters of their own"),
    ({"emulator_options": "J_stanse=0.04"}, r"unknown override.*'J_stanse': did you mean 'J_stance'"),
    ({"object_dictionary": "no/such/drive.eds"}, r"parameter 'object_dictionary' = 'no/such/drive.eds': no such"),
    ({"max_torque": 500.0, "rated_torque": 1.0}, r"max_torque = 500.0 N m is 500000 per mille"),
])
def test_drive_fmu_refuses_bad_parameters_with_their_names(drive_fmu, params, message):
    h = FmuHost(drive_fmu, "drive")
    try:
        with pytest.raises(FMICallException):
            h.init(**params)
            h.get("theta")
        assert any(re.search(message, m) for s, _, m in h.logs if s >= 3), h.logs
    finally:
        h.close()
