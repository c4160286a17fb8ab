"""The one convention for graspcore's parameter dataclasses.

:class:`~graspcore.pipeline.AdaptParams`, :class:`~graspcore.correspondence.CorrespondenceParams`
and :class:`~graspcore.features.FeatureParams` are frozen dataclasses deriving from
:class:`Params`:

* an instance is valid by construction: ``__post_init__`` calls ``validate()``, which raises
  :func:`~graspcore.errors.invalid_parameter` (a :class:`~graspcore.errors.GraspSpecError`,
  reason ``invalid_parameter``) naming the first bad field, its allowed values and the value;
  ``dataclasses.replace`` validates again;
* :meth:`Params.from_options` builds one from a mapping of options (a request, a config file)
  and refuses keys that are not fields, instead of dropping them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any, Self

from graspcore.errors import GraspSpecError


class Params:
    """Base of the frozen parameter dataclasses (see the module docstring)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :func:`~graspcore.errors.invalid_parameter` for the first bad field."""

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> Self:
        """An instance from ``options`` (field name -> value; missing fields keep defaults).

        Raises
        ------
        GraspSpecError
            Reason ``unknown_option`` when a key is not a field (the message lists the fields),
            ``invalid_parameter`` when a value is out of range.
        """
        known = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        unknown = sorted(str(k) for k in options if k not in known)
        if unknown:
            raise GraspSpecError(
                f"unknown {cls.__name__} option{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(unknown)}; the options are {', '.join(known)}",
                reason="unknown_option",
            )
        return cls(**options)
