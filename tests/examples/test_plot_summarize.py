"""plot.py and summarize.py on a synthetic store: the shared grouping and the sample std."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))
from runstore import fake_run  # noqa: E402


def test_summarize_separates_presets_and_counts_a_duplicate_seed_once(tmp_path):
    import summarize

    root = tmp_path / "runs"
    for seed, values in enumerate([(1.0, 2.0), (3.0, 6.0)]):
        fake_run(root, f"quick{seed}", seed=seed, preset="quick", values=values, frames=(10, 20), seconds=(1, 1))
    fake_run(root, "tiny0", seed=0, preset="tiny", values=(9.0, 9.0), frames=(10, 20), seconds=(1, 1))
    again = tmp_path / "again"
    fake_run(again, "quick0", seed=0, preset="quick", values=(100.0, 100.0), frames=(10, 20), seconds=(1, 1))
    text = summarize.main([f"root={root},{again}", "every=1", "metrics=train/episode_return"])
    assert "### Ant Navigation: Plain (preset quick) (2 seeds: [0, 1])" in text
    assert "### Ant Navigation: Plain (preset tiny) (1 seed: [0])" in text
    assert f"duplicate: seed 0 also in {again / 'quick0'}" in text
    # sample std (ddof=1): [2, 6] -> 2.8; the population std would print 2.0
    assert "| 2 | 20 | 4.0 ± 2.8 |" in text and "| 1 | 10 | 9.0 |" in text
    assert text.startswith("(± : mean ± sample standard deviation over seeds (ddof=1))")


@pytest.mark.parametrize("script", ["plot", "summarize"])
def test_help_lists_the_keys(script, capsys):
    module = __import__(script)
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for key in module.ARGUMENTS:
        assert f"  {key}=" in out
