"""The HTTP side: the app factory and what every endpoint shares (no endpoints here).

* :mod:`~service.api.app`: :func:`~service.api.app.create_app` and the lifespan that owns the
  database, the worker pool, the job threads and the descriptor index (a
  :class:`service.runtime.Runtime`); it mounts every router of :mod:`service.routes`;
* :mod:`~service.api.deps`: ``Annotated`` dependencies (``RuntimeDep``, ``SessionDep``, API keys);
* :mod:`~service.api.problems`: problems as ``application/problem+json`` answers and their
  OpenAPI documentation (the vocabulary itself is :mod:`service.problems`);
* :mod:`~service.api.middleware`: ASGI middleware (the request-body limit);
* :mod:`~service.api.forms`: form fields (mesh uploads, grasp JSON) parsed into problems;
* :mod:`~service.api.figures`: what the figure endpoints share (inputs, plotly.js, PNG cache);
* :mod:`~service.api.observability`: request ids, JSON access logs, Prometheus ``/metrics``.

Nothing here imports :mod:`service.routes` except the app factory.
"""
