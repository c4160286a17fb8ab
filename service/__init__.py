"""graspdb service: the REST API, storage, jobs and command-line interface over graspcore.

Layers, each calling only downwards (``docs/architecture.md`` follows one request through them):

* :mod:`service.routes`: endpoints only, one router per resource;
* :mod:`service.api`: the app factory and lifespan, dependencies, problems as HTTP, middleware,
  form parsing, figure helpers, observability;
* :mod:`service.jobs`: job status, store, the one adaptation runner, submission, the in-process
  pool, the Celery app, progress, and the functions the pool runs;
* :mod:`service.catalog`: stored demos between the callers and storage (ranking, the one
  loader, storing, the vector-index protocol, seeding);
* :mod:`service.storage`: database, ORM models, repository, migrations, pgvector;
* :mod:`service.cli`: the ``graspdb`` command (entry point ``service.cli:main``);
* beside them: :mod:`service.settings`, :mod:`service.runtime` (what the lifespan owns),
  :mod:`service.problems` (the error vocabulary) and :mod:`service.schemas` (API schemas).
"""
