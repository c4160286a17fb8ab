"""Storage: the database and everything that knows its schema.

* :mod:`~service.storage.db`: engine and sessions (SQLite: WAL, ``BEGIN IMMEDIATE`` writes);
* :mod:`~service.storage.models`: SQLAlchemy 2.0 ORM models;
* :mod:`~service.storage.repository`: keyword-only queries that take the session (the caller
  owns the transaction);
* :mod:`~service.storage.migrate`: Alembic from code (``migrations/`` beside ``service/``);
* :mod:`~service.storage.pgvector`: the pgvector column, trigger and HNSW index on PostgreSQL,
  and :class:`~service.storage.pgvector.PgVectorIndex`.

Nothing here imports the web framework, the jobs or the catalog (the job status vocabulary,
:mod:`service.jobs.status`, and the API schemas are plain data it uses).
"""
