"""Jobs: everything that runs off the request path, and the adaptation job's lifecycle.

* :mod:`~service.jobs.status`: the :class:`~service.jobs.status.JobStatus` vocabulary (once);
* :mod:`~service.jobs.requests`: the typed :class:`~service.jobs.requests.AdaptRequest`;
* :mod:`~service.jobs.store`: the job rows (create, start/claim, progress, finish, expire,
  prune, interrupt);
* :mod:`~service.jobs.runner`: the one synchronous adaptation runner and its one
  exception-to-status mapping, used by both executors below;
* :mod:`~service.jobs.submit`: what ``POST /adapt`` calls (``submit``), in-process or via Celery;
* :mod:`~service.jobs.pool`: the bounded in-process worker pool (time limits, 503 on overload);
* :mod:`~service.jobs.broker`: the Celery app and task (``graspdb worker``; no web framework);
* :mod:`~service.jobs.progress`: ``report(stage, fraction)`` from inside the work;
* :mod:`~service.jobs.compute`, :mod:`~service.jobs.figures`: the functions the pool runs
  (plain data in and out, keyword arguments, no database);
* :mod:`~service.jobs.process`: process identities (who owns an in-process job).

Nothing under ``jobs/`` imports a route.
"""
