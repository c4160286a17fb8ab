"""graspcore: the algorithm library of graspdb.

Retrieve a similar demonstration object by a spherical-harmonic shape descriptor, find a
point-to-point correspondence with a Markov random field solved by loopy belief propagation, and
adapt the demonstration grasp by hill climbing on the Ferrari-Canny quality (Kim, MIT 2007).

Only numpy, scipy and trimesh are imported here; no web, database or plotting libraries.
"""

from graspcore.errors import GraspError, MeshError
from graspcore.mesh import Mesh
from graspcore.mesh_io import ACCEPTED_FORMATS, load_mesh

__all__ = ["ACCEPTED_FORMATS", "GraspError", "Mesh", "MeshError", "load_mesh"]
__version__ = "0.1.0"
