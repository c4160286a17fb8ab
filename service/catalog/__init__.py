"""The catalog of stored demos, between the routes (and CLI, views, jobs) and the repository.

* :mod:`~service.catalog.demos`: ranking, the one loader of stored demos and candidates, storing
  and deleting demos and grasps, refreshing stale caches;
* :mod:`~service.catalog.index`: the :class:`~service.catalog.index.VectorIndex` protocol and the
  exact in-memory index (pgvector's is :class:`service.storage.pgvector.PgVectorIndex`);
* :mod:`~service.catalog.records`: the frozen records it hands over (picklable plain data);
* :mod:`~service.catalog.features`: cache versions and (de)serialisation of demo features;
* :mod:`~service.catalog.seeding`: loading a library folder as demos.

Nothing here imports the web framework, a route or :mod:`service.jobs` (CPU work comes in as
callables).
"""
