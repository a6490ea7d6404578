"""Class -> cost profiles."""

import pytest

from companion.mapping.costs import PROFILES, get_profile


def test_profiles() -> None:
    assert set(PROFILES) >= {"default", "baxall", "singapore", "paper-literal"}
    d = get_profile("default").costs
    names = {
        "water": 5,
        "pool": 7,
        "paved": 1,
        "car": 17,
        "window": 11,
        "grass": 3,
        "dirt": 2,
        "gravel": 4,
        "vegetation": 8,
        "marker": 21,
    }
    high = [d[names[k]] for k in ("water", "pool", "paved", "car", "window")]
    low = [d[names[k]] for k in ("grass", "dirt", "gravel", "vegetation")]
    assert min(high) > max(low)
    assert d[names["marker"]] == d.min()
    assert get_profile("paper-literal").costs[22] == 1.0
    assert get_profile("paper-literal").costs[11] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="cost_profile"):
        get_profile("nope")
