"""``import warpick`` stays light: heavy libraries load only when a name that needs them is used."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("torch", "newton", "coacd", "warp", "trimesh", "lightning", "matplotlib")


def _loaded_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(result.stdout.split())


def test_import_warpick_is_light():
    assert _loaded_after("import warpick") == set()


def test_public_names_resolve_lazily():
    import warpick

    for name in warpick.__all__:
        assert getattr(warpick, name) is not None
    # Loading the mesh API pulls in trimesh, not the simulator or learning stack.
    assert _loaded_after("import warpick; warpick.load_mesh") == {"trimesh"}


def test_a_simulator_release_outside_the_declared_range_is_named(monkeypatch):
    """Newton or Warp at a release warpick was not measured with: one line each, naming the
    installed release and the declared range; the installed (declared) releases give none."""
    from warpick import _runs
    from warpick._warp import unmeasured_versions

    assert unmeasured_versions() == []
    installed = _runs.run_versions()
    monkeypatch.setattr(_runs, "run_versions", lambda: {**installed, "newton": "1.9.0"})
    (line,) = unmeasured_versions()
    assert line.startswith("newton 1.9.0 is installed; warpick's figures were measured with newton")
    assert "<1.9" in line and ">=1.8" in line
