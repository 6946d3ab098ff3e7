"""The wearer's factors on J and B and their drift (plants.config.KneePlantConfig.wearer_factors,
plants/README.md, "The wearer"): defaults that leave the plant as it was, the scaling of the
nominal and the drawn values, the ramp, and the refusals."""

from __future__ import annotations

import pytest

from gacpp.plants import BOUNDS, TABLE2, KneePlant, KneePlantConfig, scenario

H = 1e-3
J_ST, B_ST = TABLE2["stance"]["J"][0], TABLE2["stance"]["B"][0]
J_SW, B_SW = TABLE2["swing"]["J"][0], TABLE2["swing"]["B"][0]


def _segments(plant: KneePlant, n: int, length: int = 50) -> list[tuple[bool, float, float, float]]:
    """n phase segments of ``length`` steps (stance first) at zero torque: (stance, start, J, B)."""
    out = []
    for i in range(n):
        stance = i % 2 == 0
        for _ in range(length):
            plant.step(0.0, stance, H)
        out.append((stance, plant.segment_start, plant.J, plant.B))
    return out


def test_the_defaults_are_table_2():
    cfg = KneePlantConfig()
    assert cfg.wearer_factors(True, 0.0) == cfg.wearer_factors(False, 1e6) == (1.0, 1.0)
    assert all(BOUNDS[f"{q}_{ph}_factor"][0] <= 1.0 <= BOUNDS[f"{q}_{ph}_factor"][1]
               for q in "JB" for ph in ("stance", "swing"))
    plant = KneePlant(scenario("walkon", seed=4))
    assert [s[2:] for s in _segments(plant, 6)] == [s[2:] for s in _segments(
        KneePlant(scenario("walkon", seed=4, J_stance_factor=1.0, B_swing_drift=0.0)), 6)]


def test_factors_scale_the_nominal_values():
    plant = KneePlant(scenario("ideal", J_stance_factor=0.5, B_stance_factor=0.5, J_swing_factor=2.0,
                               B_swing_factor=0.0))
    assert (plant.J, plant.B) == (J_ST * 0.5, B_ST * 0.5)  # before the first step: the stance values
    segs = _segments(plant, 4)
    assert [s[2:] for s in segs] == [(J_ST * 0.5, B_ST * 0.5), (J_SW * 2.0, 0.0)] * 2


def test_factors_scale_the_draws_which_stay_the_same():
    """With variation the same seed draws the same numbers; each is scaled by its phase's factor."""
    base = _segments(KneePlant(scenario("walkon", seed=7)), 8)
    half = _segments(KneePlant(scenario("walkon", seed=7, J_stance_factor=0.5, B_stance_factor=0.5,
                                        J_swing_factor=0.5, B_swing_factor=0.5)), 8)
    assert [(j * 0.5, b * 0.5) for _, _, j, b in base] == [(j, b) for _, _, j, b in half]
    assert len({j for _, _, j, _ in base}) == 8  # drawn anew at every segment


def test_a_drift_ramps_the_factor_over_the_segments():
    """B_swing from 1x to 2x over 3 s starting 1 s after t0: each swing segment takes the factor
    at its start (held over the segment), linear in between, held at 2x after the ramp."""
    t0 = 0.5
    cfg = scenario("ideal", B_swing_drift=1.0, drift_start=1.0, drift_duration=3.0, t0=t0)
    segs = _segments(KneePlant(cfg), 50, length=200)
    for stance, start, J, B in segs:
        r = min(max((start - t0 - 1.0) / 3.0, 0.0), 1.0)
        assert (J, B) == ((J_ST, B_ST) if stance else (J_SW, B_SW * (1.0 + r)))
    swings = [B for stance, _, _, B in segs if not stance]
    assert swings[0] == B_SW and swings[-1] == 2.0 * B_SW and sorted(swings) == swings and len(set(swings)) > 5


def test_ramps_combine_per_phase_and_quantity():
    cfg = scenario("ideal", J_stance_factor=0.8, J_stance_drift=-0.3, B_stance_drift=0.5, drift_duration=10.0)
    assert cfg.wearer_factors(True, 5.0) == (0.8 + -0.3 * 0.5, 1.0 + 0.5 * 0.5)
    assert cfg.wearer_factors(False, 5.0) == (1.0, 1.0)
    assert cfg.wearer_factors(True, 20.0) == (0.8 - 0.3, 1.5)


@pytest.mark.parametrize("override, message", [
    ({"J_stance_drift": -0.95}, "J_stance_drift = -0.95: expected a value that keeps J_stance_factor + "
                                "J_stance_drift = 0.050000000000000044 within the factor's range [0.1, 10.0]"),
    ({"B_swing_factor": 4.0, "B_swing_drift": 7.0}, "B_swing_factor + B_swing_drift = 11.0 within"),
    ({"J_swing_factor": 0.05}, "J_swing_factor = 0.05: expected a value >= 0.1"),
    ({"drift_duration": 0.0}, "drift_duration = 0.0: expected a value >= 0.001 s"),
])
def test_factors_out_of_their_range_are_refused(override, message):
    with pytest.raises(ValueError, match="KneePlantConfig"):
        scenario("ideal", **override)
    with pytest.raises(ValueError) as err:
        scenario("ideal", **override)
    assert message in str(err.value)


def test_the_motor_inertia_is_checked_against_the_scaled_inertia():
    """With compliance the load side gets J - motor_inertia for every J of the run: the smallest
    factor (over the drift) counts."""
    scenario("walkon", J_swing_factor=0.5)  # 0.5 x 0.0036194 > 0.0015
    with pytest.raises(ValueError) as err:
        scenario("walkon", J_swing_factor=1.0, J_swing_drift=-0.7)
    assert ("motor_inertia = 0.0015: expected a value below the smallest total inertia the plant can take "
            "(J_swing_min x 0.30000000000000004 (the smallest J_swing factor) = 0.0010858200000000001 kg m^2)"
            in str(err.value))
    scenario("ideal", J_swing_factor=1.0, J_swing_drift=-0.7)  # rigid: no motor side, no limit
