"""Synthetic data sets: generated meshes for tests, benchmarks and the seed library.

Nothing in the pipeline imports this package; it is data, not algorithm.

* :mod:`graspcore.datasets.families` -- parametric household objects (mug, glass, bottle ...)
  with ground-truth correspondences (:func:`~graspcore.datasets.families.true_image`) and
  force-closure demo grasps (:func:`~graspcore.datasets.families.demo_grasps`); the seed
  library (``seed_data/generate.py``) is made from them.
* :mod:`graspcore.datasets.sweep` -- the closed swept surfaces (surfaces of revolution, tubes
  along a curve) those objects are built from, each with a ``(part, u, v)`` domain.
* :mod:`graspcore.datasets.primitives` -- simple shape families from trimesh primitives (box,
  cylinder, torus ...), randomly scaled and placed: retrieval test and benchmark data.
"""
