"""graspcore: the algorithm library of graspdb.

Retrieve a similar demonstration object by a spherical-harmonic shape descriptor, find a
point-to-point correspondence with a Markov random field solved by loopy belief propagation, and
adapt the demonstration grasp by hill climbing on the Ferrari-Canny quality (Kim, MIT 2007).

One module per stage:

* :mod:`~graspcore.mesh_io` (bytes -> validated mesh), :mod:`~graspcore.mesh` (the
  :class:`Mesh` and its cached geometry), :mod:`~graspcore.grasp` (grasp JSON);
* :mod:`~graspcore.descriptor` and :mod:`~graspcore.retrieval` (rank demos by shape);
* :mod:`~graspcore.features` and :mod:`~graspcore.correspondence` (MRF + loopy BP);
* :mod:`~graspcore.quality` (wrenches, epsilon_L1 / L-infinity; its nearest-facet search is the
  private ``_polytope``);
* :mod:`~graspcore.adaptation` (contact transfer + hill climbing: ``adapt_grasp``),
  :mod:`~graspcore.upright` (the ``upright`` option) and :mod:`~graspcore.pipeline`
  (``adapt``: prepare the target, try each candidate, judge, choose -- the one entry point),
  :mod:`~graspcore.library` (``adapt_meshes``: the one call from files or a library folder);
* :mod:`~graspcore.viz` (figures; plotting imported lazily);
* shared: :mod:`~graspcore.errors` (every input error is a :class:`GraspError` with a
  ``reason``), :mod:`~graspcore.params` (parameter dataclasses valid by construction, built
  strictly from options), :mod:`~graspcore.constants`, :mod:`~graspcore.typed`.

:mod:`graspcore.datasets` holds generated data (household families with ground truth, their
swept surfaces, primitive shape families) for tests, benchmarks and the seed library; nothing
above imports it. A new pipeline stage is a module of its own, called from a named step of
:mod:`~graspcore.pipeline`.

Only numpy, scipy and trimesh are imported by graspcore; no web, database or plotting libraries.
Importing the package itself is cheap: :class:`Mesh`, :func:`load_mesh` and
:data:`ACCEPTED_FORMATS` (numpy, scipy, trimesh) are imported on first use, so a program that
needs only :mod:`graspcore.errors` or :mod:`graspcore.constants` (the CLI's ``--help``) does not
pay for trimesh.
"""

from typing import TYPE_CHECKING, Any

from graspcore.errors import GraspError, MeshError

if TYPE_CHECKING:
    from graspcore.mesh import Mesh
    from graspcore.mesh_io import ACCEPTED_FORMATS, load_mesh

__all__ = ["ACCEPTED_FORMATS", "GraspError", "Mesh", "MeshError", "load_mesh"]
__version__ = "0.1.0"

_LAZY = {"Mesh": "graspcore.mesh", "ACCEPTED_FORMATS": "graspcore.mesh_io",
         "load_mesh": "graspcore.mesh_io"}


def __getattr__(name: str) -> Any:
    """``Mesh``, ``load_mesh`` and ``ACCEPTED_FORMATS``, imported on first use (PEP 562)."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'graspcore' has no attribute {name!r}")
