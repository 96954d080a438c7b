"""A model builder of a URDF arm whose payload and link inertials are parameters (for `robust_certify`, sweeps)."""

from __future__ import annotations

import functools
from typing import Callable, Sequence

from .._errors import InputError
from .._loop._system import MechanicalSystem
from ._urdf import from_urdf

__all__ = ["UrdfBuilder", "urdf_builder"]


class UrdfBuilder:
    """``builder(**values) -> MechanicalSystem``: the arm with these payload and link-parameter values.

    ``keywords`` lists the parameters (``"payload"`` first when the arm carries one, then the
    link parameters ``LINK.KIND``, which are not Python identifiers, so they are passed as
    ``builder(**{"panda_link3.mass": 3.0})``). A link parameter left out keeps the URDF's value,
    the payload 0 kg.
    """

    def __init__(self, build: Callable[..., MechanicalSystem], link_parameters: Sequence[str] = (), payload=False):
        self._build = build
        self.link_names = tuple(str(k) for k in link_parameters)
        self.payload = bool(payload)
        self.keywords = (("payload",) if self.payload else ()) + self.link_names
        self.__name__ = getattr(build, "__name__", "urdf")

    def __call__(self, **values) -> MechanicalSystem:
        unknown = [k for k in values if k not in self.keywords]
        if unknown:
            raise InputError(
                f"parameter {unknown[0]!r}: this URDF builder takes {', '.join(self.keywords) or 'no parameters'}."
            )
        kw: dict = {}
        if self.link_names:
            kw["link_parameters"] = {k: values.get(k) for k in self.link_names}
        if self.payload:
            kw["payload"] = float(values.get("payload", 0.0))
        return self._build(**kw)


def urdf_builder(path_or_string, link_parameters: Sequence[str] = (), *, payload: bool = False, **kw) -> UrdfBuilder:
    """A builder of `from_urdf` systems whose link parameters (and payload) are keyword parameters.

    Parameters
    ----------
    path_or_string : str, os.PathLike or bytes
        The URDF (`from_urdf`).
    link_parameters : sequence of str
        Names ``LINK.KIND`` (`from_urdf`'s ``link_parameters``), e.g. ``["panda_link3.mass"]``.
    payload : bool
        The arm carries a payload (``payload`` is then a parameter; ``payload_link`` and
        ``payload_offset`` go in ``kw``).
    **kw
        Other `from_urdf` arguments (``locked_joints``, ``gravity``, ...).

    Returns
    -------
    UrdfBuilder
        ``builder(**values)`` builds the arm; ``builder.keywords`` lists its parameters. Names are
        checked when it builds (`from_urdf` raises `ModelError` for an unknown link or kind).

    Examples
    --------
    >>> b = urdf_builder("arm.urdf", ["link2.mass"])  # doctest: +SKIP
    >>> nominal = b()  # the URDF's values  # doctest: +SKIP
    >>> rc = robust_certify(pid_pbc(nominal, ...), {"link2.mass": (0.8, 1.4)}, builder=b)  # doctest: +SKIP
    """
    build = functools.partial(from_urdf, path_or_string, **kw)
    functools.update_wrapper(build, from_urdf)
    return UrdfBuilder(build, link_parameters, payload)
