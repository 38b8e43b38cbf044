"""The report runner on a tiny study of its own (the real studies run in `rcm-cosim report`)."""

import pytest

from rcm_cosim.studies.runner import discover, run_report

STUDY = '''
TITLE = "A tiny study"
from pathlib import Path
def run_study(out_dir):
    out = Path(out_dir); out.mkdir(parents=True, exist_ok=True)
    (out / "tiny.md").write_text("# tiny\\n")
    (out / "data.json").write_text("{}")
    return [out / "tiny.md", out / "data.json"]
'''


def test_report_runs_studies_and_writes_index(tmp_path):
    studies = tmp_path / "analysis"
    studies.mkdir()
    (studies / "tiny.py").write_text(STUDY)
    index = run_report(tmp_path / "reports", studies)
    text = index.read_text()
    assert "A tiny study" in text and "tiny/tiny.md" in text and "tiny/data.json" in text
    assert "experiment-one-zigzag" in (tmp_path / "reports" / "parameters.md").read_text()


def test_bad_study_folder_and_names(tmp_path):
    with pytest.raises(FileNotFoundError, match="studies folder not found"):
        discover(tmp_path / "nope")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "bad.py").write_text("x = 1\n")
    with pytest.raises(AttributeError, match="run_study"):
        run_report(tmp_path / "r", tmp_path / "a")
    with pytest.raises(ValueError, match="unknown studies"):
        run_report(tmp_path / "r", only=["zzz"])


def test_packaged_studies_found_without_a_checkout(tmp_path, monkeypatch):
    """The packaged studies are modules of the package: found from any working directory."""
    monkeypatch.chdir(tmp_path)
    studies = discover()
    assert list(studies) == ["table1", "stability", "robustness"]
    assert all(callable(m.run_study) for m in studies.values())


PROGRESS_STUDY = '''
from pathlib import Path
def run_study(out_dir, on_progress=None):
    out = Path(out_dir); out.mkdir(parents=True, exist_ok=True)
    on_progress("first half", 0, 2)
    on_progress("second half", 1, 2)
    on_progress("done", 2, 2)
    (out / "p.md").write_text("# p\\n")
    return [out / "p.md"]
'''


def test_a_study_that_takes_on_progress_gets_a_bar(tmp_path, capsys):
    studies = tmp_path / "s"
    studies.mkdir()
    (studies / "p.py").write_text(PROGRESS_STUDY)
    (studies / "tiny.py").write_text(STUDY)  # without on_progress: a bar of one step around it
    index = run_report(tmp_path / "reports", studies, quiet=False)
    assert "p/p.md" in index.read_text() and "tiny/tiny.md" in index.read_text()
    assert capsys.readouterr().err == ""  # stderr is not a terminal here: no bar drawn
