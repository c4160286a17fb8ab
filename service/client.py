"""A typed Python client for a running graspdb service.

>>> from service.client import Client
>>> with Client("http://127.0.0.1:8000") as api:                     # doctest: +SKIP
...     demo = api.add_demo("examples/ball.ply", "examples/ball.grasp.json",
...                         name="ball", category="ball")
...     result = api.adapt("new_mug.ply", k=5, progress=print)
...     print(result.status, result.result.grasp if result.success else None)

Every method answers the service's own response model (:mod:`service.schemas`: ``DemoPublic``,
``AdaptationPublic``, ...). An error answer raises :class:`ProblemError`, which carries the RFC
9457 problem document (``kind``, ``status``, ``detail`` and its extra members such as
``existing`` of a ``demo-duplicate``). A mesh is a path, bytes (with ``format``) or a
``trimesh.Trimesh``; grasps are a path to grasp JSON, the JSON text, or the decoded object.
Options that this client does not name are sent as form fields as given (``**fields``), so a
new ``POST /adapt`` field works before the client knows it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Self

import httpx

from service.problems import TYPE_BASE
from service.schemas import (
    AdaptationPublic,
    DemoPublic,
    DemosPublic,
    JobPublic,
    QualityPublic,
    RetrievePublic,
)

MeshInput = str | Path | bytes | Any
"""A mesh file's path, its bytes (give ``format``) or a ``trimesh.Trimesh`` (sent as PLY)."""
GraspsInput = str | Path | Mapping[str, Any] | list[Any]
"""A grasp JSON file's path, grasp JSON text, or one grasp (dict) or a list of them."""
Progress = Callable[[JobPublic], None]
"""Called with the job each time :meth:`Client.adapt` polls it."""


class ProblemError(Exception):
    """An error answer of the service, with its RFC 9457 problem document.

    Attributes
    ----------
    status : int
        The HTTP status.
    problem : dict
        The problem document (``type``, ``title``, ``status``, ``detail``, ``instance`` and
        any extra members); for an answer that is not a problem document, one made up from the
        status and the first 200 characters of the body, with ``type`` ``about:blank``.
    """

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        self.status = status
        self.problem = problem
        super().__init__(f"{status} {problem.get('title', '')}: {problem.get('detail', '')}")

    @property
    def kind(self) -> str:
        """The stable kind, e.g. ``not-found`` (the ``type`` URI's last part)."""
        return str(self.problem.get("type", "")).removeprefix(TYPE_BASE)

    @property
    def detail(self) -> str:
        return str(self.problem.get("detail", ""))

    @classmethod
    def from_response(cls, response: httpx.Response) -> ProblemError:
        try:
            body = response.json()
        except ValueError:
            body = None
        if not isinstance(body, dict) or "type" not in body:
            body = {"type": "about:blank", "title": response.reason_phrase,
                    "status": response.status_code, "detail": response.text[:200]}
        return cls(response.status_code, body)


def _mesh_part(mesh: MeshInput, format: str | None) -> tuple[tuple[str, bytes], str | None]:
    """(the ``mesh`` file part, the ``format`` field) for a mesh given in any accepted form."""
    if isinstance(mesh, str | Path):
        path = Path(mesh)
        return (path.name, path.read_bytes()), format
    if isinstance(mesh, bytes | bytearray | memoryview):
        return (f"mesh.{format}" if format else "mesh", bytes(mesh)), format
    export = getattr(mesh, "export", None)
    if callable(export):  # trimesh.Trimesh
        return ("mesh.ply", bytes(export(file_type="ply"))), None
    raise TypeError(f"mesh must be a path, bytes or a trimesh.Trimesh, not {type(mesh).__name__}")


def _grasps_text(grasps: GraspsInput) -> str:
    """Grasp JSON text from a path, JSON text or the decoded object."""
    if isinstance(grasps, Path):
        return grasps.read_text()
    if isinstance(grasps, str):
        return grasps if grasps.lstrip()[:1] in ("{", "[") else Path(grasps).read_text()
    return json.dumps(grasps)


def _form(**fields: Any) -> dict[str, str]:
    """Form fields as strings (booleans as ``true``/``false``), None ones left out."""
    out = {}
    for key, value in fields.items():
        if value is not None:
            out[key] = ("true" if value else "false") if isinstance(value, bool) else str(value)
    return out


class Client:
    """A graspdb service at ``base_url`` (e.g. ``http://127.0.0.1:8000``).

    Parameters
    ----------
    base_url : str
        The service's address.
    api_key : str, optional
        Sent as ``X-API-Key`` (needed for writes when the service has keys configured).
    timeout : float
        Seconds for one request; an adaptation with ``wait=True`` and no ``progress`` is one
        request, so it needs the service's own time limit (default 300 s).
    transport : httpx.BaseTransport, optional
        E.g. ``httpx.ASGITransport`` is async-only; tests pass a ``MockTransport`` or use a
        live server.
    """

    def __init__(self, base_url: str, api_key: str | None = None, *, timeout: float = 300.0,
                 transport: httpx.BaseTransport | None = None) -> None:
        headers = {"X-API-Key": api_key} if api_key else {}
        self.base_url = base_url.rstrip("/")
        self.http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout,
                                 transport=transport)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request; an error answer raises :class:`ProblemError`, a transport failure
        ``httpx.HTTPError``."""
        response = self.http.request(method, path, **kwargs)
        if response.status_code >= 400:
            raise ProblemError.from_response(response)
        return response

    # demos ---------------------------------------------------------------------------------

    def add_demo(self, mesh: MeshInput, grasps: GraspsInput, *, name: str, category: str,
                 format: str | None = None) -> DemoPublic:
        """``POST /demos``: store a demo (its grasps' qualities come back)."""
        part, fmt = _mesh_part(mesh, format)
        r = self.request("POST", "/demos", files={"mesh": part}, data=_form(
            grasps=_grasps_text(grasps), name=name, category=category, format=fmt))
        return DemoPublic.model_validate(r.json())

    def list_demos(self, *, category: str | None = None, skip: int = 0,
                   limit: int = 50) -> DemosPublic:
        """``GET /demos``: one page of demo summaries."""
        params = _form(category=category, skip=skip, limit=limit)
        return DemosPublic.model_validate(self.request("GET", "/demos", params=params).json())

    def get_demo(self, demo_id: int) -> DemoPublic:
        """``GET /demos/{id}``: one demo with its grasps."""
        return DemoPublic.model_validate(self.request("GET", f"/demos/{int(demo_id)}").json())

    def get_demo_mesh(self, demo_id: int) -> bytes:
        """``GET /demos/{id}/mesh``: the mesh file as uploaded."""
        return self.request("GET", f"/demos/{int(demo_id)}/mesh").content

    def delete_demo(self, demo_id: int) -> None:
        """``DELETE /demos/{id}``."""
        self.request("DELETE", f"/demos/{int(demo_id)}")

    # computations ---------------------------------------------------------------------------

    def quality(self, mesh: MeshInput, grasp: GraspsInput, *, format: str | None = None,
                **fields: Any) -> QualityPublic:
        """``POST /quality``: epsilon_L1, epsilon_Linf and force closure of one grasp."""
        part, fmt = _mesh_part(mesh, format)
        r = self.request("POST", "/quality", files={"mesh": part},
                         data=_form(grasp=_grasps_text(grasp), format=fmt, **fields))
        return QualityPublic.model_validate(r.json())

    def retrieve(self, mesh: MeshInput, *, k: int = 5, format: str | None = None,
                 **fields: Any) -> RetrievePublic:
        """``POST /retrieve``: the ``k`` stored demos nearest in shape."""
        part, fmt = _mesh_part(mesh, format)
        r = self.request("POST", "/retrieve", files={"mesh": part},
                         data=_form(k=k, format=fmt, **fields))
        return RetrievePublic.model_validate(r.json())

    def adapt(self, mesh: MeshInput, *, wait: bool = True, progress: Progress | None = None,
              poll_interval: float = 0.5, deadline: float | None = None,
              format: str | None = None, **fields: Any) -> AdaptationPublic | JobPublic:
        """``POST /adapt``: adapt a stored grasp to ``mesh``.

        Parameters
        ----------
        wait : bool
            True: answer the finished adaptation. False: answer the queued job at once.
        progress : callable, optional
            With ``wait``: the job is polled every ``poll_interval`` s and ``progress(job)``
            called each time (``job.stage``, ``job.progress``); without it the service holds
            the one request until the adaptation is done.
        deadline : float, optional
            Seconds to poll before raising ``TimeoutError`` (default: no limit; the service
            ends a job itself at its time limit).
        **fields
            ``k``, ``demo_id``, ``category``, ``epsilon``, ``friction``, ``upright``,
            ``label``, ``seed`` and any other form field of ``POST /adapt``.
        """
        part, fmt = _mesh_part(mesh, format)
        queued = progress is not None or not wait
        r = self.request("POST", "/adapt", files={"mesh": part},
                         data=_form(format=fmt, wait=not queued, **fields))
        if r.status_code != 202:
            return AdaptationPublic.model_validate(r.json())
        job = JobPublic.model_validate(r.json())
        if not wait:
            return job
        return self.wait(job, progress=progress, poll_interval=poll_interval, deadline=deadline)

    def wait(self, job: JobPublic | str, *, progress: Progress | None = None,
             poll_interval: float = 0.5, deadline: float | None = None) -> AdaptationPublic:
        """Poll ``GET /jobs/{id}`` until the job has finished; answer its adaptation.

        A job that ended in a problem (no demos, a time limit, ...) raises it as
        :class:`ProblemError`, as ``POST /adapt`` with ``wait=true`` answers it."""
        job_id = job if isinstance(job, str) else job.id
        until = None if deadline is None else time.monotonic() + deadline
        while True:
            current = self.get_job(job_id)
            if progress is not None:
                progress(current)
            if current.status not in ("queued", "running"):
                done = self.get_adaptation(job_id)
                if done.error is not None:
                    raise ProblemError(int(done.error.get("status", 500)), done.error)
                return done
            if until is not None and time.monotonic() > until:
                raise TimeoutError(f"job {job_id} still {current.status} after {deadline} s")
            time.sleep(poll_interval)

    def get_job(self, adaptation_id: str) -> JobPublic:
        """``GET /jobs/{id}``: the job's status, stage and progress."""
        return JobPublic.model_validate(self.request("GET", f"/jobs/{adaptation_id}").json())

    def get_adaptation(self, adaptation_id: str) -> AdaptationPublic:
        """``GET /adaptations/{id}``: the stored adaptation with its full result."""
        r = self.request("GET", f"/adaptations/{adaptation_id}")
        return AdaptationPublic.model_validate(r.json())
