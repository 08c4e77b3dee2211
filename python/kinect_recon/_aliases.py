"""The module paths from before the package was grouped by job (issue 26), kept working.

``kinect_recon.engine`` *is* ``kinect_recon.method.engine``: the same module object, not a copy
or a re-export, so attributes set on one (``monkeypatch``) are seen through the other, and a
class keeps one identity. An import of an old path is answered by :class:`_OldPaths`, a
:data:`sys.meta_path` finder that imports the new module and puts it in :data:`sys.modules`
under the old name too (the "module replaces itself in sys.modules" case the import system
supports). The old paths are not files, so the tree shows the layout only; docs/layout.md has
the same table.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
from typing import Sequence

#: Old module path -> new module path, both under ``kinect_recon``. A package's submodules follow
#: it (``kinect_recon.baselines.filters`` -> ``kinect_recon.evaluation.baselines.filters``).
OLD_PATHS: dict[str, str] = {
    # io/: files in and out (``kinect_recon.io`` itself was io.py; it is now the package)
    "bvh": "io.bvh",
    "mocap": "io.mocap",
    "keraal": "io.keraal",
    "msr": "io.msr",
    "uiprmd": "io.uiprmd",
    "sync": "io.sync",
    # method/: the model, its training and its run-time
    "model": "method.model",
    "train": "method.train",
    "engine": "method.engine",
    "skeleton_fit": "method.skeleton_fit",
    "novelty": "method.novelty",
    "default": "method.default",
    # selection/: choosing the trained predictor by cross-validation
    "select": "selection.select",
    "tune": "selection.tune",
    # evaluation/: scores, the method registry, the report's data, the peer methods
    "evaluate": "evaluation.evaluate",
    "metrics": "evaluation.metrics",
    "methods": "evaluation.methods",
    "baselines": "evaluation.baselines",
    # viz/: every figure, GIF and 3D view
    "report_plots": "viz.report_plots",
    "viewer": "viz.viewer",
    "_demo_plots": "viz.demo_plots",
    "_live_view": "viz.live_view",
    # apps/: what the command line runs
    "live": "apps.live",
    "batch": "apps.batch",
    "_dask": "apps._dask",
    "demo": "apps.demo",
    "report": "apps.report",
}

_ROOT = __name__.rpartition(".")[0]


def new_path(fullname: str) -> str | None:
    """The module that old path ``fullname`` names now, or None if it is not an old path."""
    if not fullname.startswith(_ROOT + "."):
        return None
    rest = fullname[len(_ROOT) + 1:]
    for old, new in OLD_PATHS.items():
        if rest == old or rest.startswith(old + "."):
            return f"{_ROOT}.{new}{rest[len(old):]}"
    return None


class _OldPaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers the old paths of :data:`OLD_PATHS` with the modules at their new paths."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: types.ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if new_path(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> None:
        return None                     # a placeholder; exec_module replaces it

    def exec_module(self, module: types.ModuleType) -> None:
        new = new_path(module.__name__)
        assert new is not None
        sys.modules[module.__name__] = importlib.import_module(new)


def install() -> None:
    """Put the finder first on :data:`sys.meta_path` (once): before the path finder, which would
    otherwise load a second copy of a submodule of a moved package under its old name."""
    if not any(isinstance(f, _OldPaths) for f in sys.meta_path):
        sys.meta_path.insert(0, _OldPaths())
