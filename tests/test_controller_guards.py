"""The Python controller's guards: states, models and parameters it refuses (with the reason)
instead of failing later, and the estimator's corner cases that must not raise."""

from __future__ import annotations

import pytest

from gacpp.core.controller import GacppController


def test_a_state_with_an_open_segment_at_phase_minus_one_is_refused():
    """Phase -1 (no segment fed yet) with a segment open is no state the adaptation reaches."""
    ctl = GacppController(adapt=True)
    state = ctl.get_state()
    state["adaptation"]["open"] = True
    with pytest.raises(ValueError, match="adaptation's segment is out of range"):
        GacppController(adapt=True).set_state(state)
    for key, value in (("phase", 2), ("skip", 3)):
        bad = ctl.get_state()
        bad["adaptation"][key] = value
        with pytest.raises(ValueError, match="out of range"):
            GacppController(adapt=True).set_state(bad)
    GacppController(adapt=True).set_state(ctl.get_state())
