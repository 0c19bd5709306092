"""benchmarks.celeba_deviation: curves are compared at common sample counts, and the verdict follows the ratio."""

import pytest

from benchmarks.celeba_deviation import compare


def _curve(values: dict[int, float]) -> list[dict]:
    return [{"samples_seen": s, "valid_rec": v} for s, v in values.items()]


def test_compare_matches_points_by_samples_seen_and_keeps_the_lower_error():
    sigmoid = _curve({100: 0.05, 200: 0.04, 300: 0.03, 400: 0.02})
    tanh = _curve({100: 0.06, 200: 0.05, 250: 0.01, 300: 0.033})  # 250 has no partner: ignored
    out = compare(tanh, sigmoid, "tanh", "sigmoid")
    assert [p["samples_seen"] for p in out["points"]] == [100, 200, 300]
    assert out["at_samples_seen"] == 300 and out["tanh_valid_rec"] == 0.033 and out["sigmoid_valid_rec"] == 0.03
    assert out["tanh_over_sigmoid_last5"] == pytest.approx((0.06 / 0.05 + 0.05 / 0.04 + 0.033 / 0.03) / 3)
    assert out["kept"] == "sigmoid"
    assert compare(_curve({100: 0.01}), sigmoid, "tanh", "sigmoid")["kept"] == "tanh"


def test_compare_refuses_curves_without_a_common_point():
    with pytest.raises(SystemExit, match="no common"):
        compare(_curve({150: 0.1}), _curve({100: 0.1}), "input", "fc")


def test_compare_names_its_keys_after_the_two_choices_and_carries_the_loss_where_both_have_it():
    ours = [{"samples_seen": 100, "valid_rec": 0.02, "valid_loss": 0.03}]
    alt = [{"samples_seen": 100, "valid_rec": 0.01, "valid_loss": 0.025}]
    out = compare(alt, ours, "input", "fc")
    assert out["points"] == [{"samples_seen": 100, "input_valid_rec": 0.01, "fc_valid_rec": 0.02,
                              "input_valid_loss": 0.025, "fc_valid_loss": 0.03}]
    assert out["input_over_fc_last5"] == pytest.approx(0.5) and out["kept"] == "input"


def test_a_difference_within_the_tie_margin_keeps_our_choice():
    ours = _curve({100: 0.0200})
    assert compare(_curve({100: 0.0197}), ours, "input", "fc")["kept"] == "fc"  # 1.5 % lower: a tie
    assert compare(_curve({100: 0.0197}), ours, "input", "fc")["within_tie_margin"]
    assert compare(_curve({100: 0.0190}), ours, "input", "fc")["kept"] == "input"  # 5 % lower
