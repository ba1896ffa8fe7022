"""experiments.closing_study's plan syntax and its errors (the study itself runs on a
checkpoint of a real run: experiments/results/tracking_gn.md section 13)."""
import pytest

from experiments.closing_study import main, parse_plan


def test_parse_plan():
    assert parse_plan("rt,ba:200,rt") == [("rt", 1.0), ("ba", 200), ("rt", 1.0)]
    assert parse_plan(" ba:5 , rt:0.5 ") == [("ba", 5), ("rt", 0.5)]


@pytest.mark.parametrize("bad", ["", "ba", "ba:0", "ba:x", "rt:0", "rt:2", "rt:x", "gn:3"])
def test_bad_plans_are_named(bad):
    with pytest.raises(ValueError, match="plan|empty"):
        parse_plan(bad)


def test_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path), str(tmp_path / "out"), "ba:10"]) == 2
    assert "metrics.json" in capsys.readouterr().err
