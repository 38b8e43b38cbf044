"""The controller core's build: compiled once, cached by content hash, its build time printed on first use."""

import pytest

from rcm_cosim.native import build
from rcm_cosim.plants.spec import FmuBuildError


@pytest.fixture
def fresh_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("RCM_COSIM_FMU_DIR", str(tmp_path))
    build.library_path.cache_clear()
    yield tmp_path
    build.library_path.cache_clear()


def test_first_use_compiles_and_prints_its_time_then_reuses(fresh_dir, capsys):
    path = build.library_path()
    assert path.parent == fresh_dir / "native" and path.is_file()
    assert build.digest(build.source_files())[:16] in path.name
    err = capsys.readouterr().err
    assert "compiled the controller core" in err and f"{path.name} in " in err
    build.library_path.cache_clear()
    assert build.library_path() == path  # the cached library: no second build, nothing printed
    assert capsys.readouterr().err == ""


def test_digest_follows_every_file():
    files = build.source_files()
    assert set(files) == {"ctrl.c", "ctrl.h", "dynamics.c", "dynamics.h", "lwr4plus_params.c", "lwr4plus_params.h"}
    changed = dict(files, **{"dynamics.c": files["dynamics.c"] + "\n"})
    assert build.digest(changed) != build.digest(files)


def test_compile_error_names_the_file(fresh_dir, monkeypatch):
    files = dict(build.source_files(), **{"ctrl.c": "int broken(void) { return }\n"})
    monkeypatch.setattr(build, "source_files", lambda: files)
    with pytest.raises(FmuBuildError, match=r"compiling the controller core failed(.|\n)*ctrl.c:1"):
        build.library_path()
