"""Integrator settings: one dataclass per integrator, one scene-file section, one command-line flag.

An integrator that takes settings names its settings class in the registry
(``film.Integrator.options``); every such class derives from
:class:`IntegratorOptions` (frozen, validated in ``__post_init__``):

* ``bdpt``: ``bdpt.BDPTOptions`` (the MIS heuristic);
* ``pssmlt``, ``mala_pss``, ``hmc_pss``: ``pss_kernels.MCMCOptions``;
* ``mmlt``: ``mmlt.MMLTOptions`` (``MCMCOptions`` and BDPT's heuristic);
* ``mlt``: ``mlt.MLTOptions`` (chains, bootstrap, mutation probabilities).

Where settings come from, later over earlier: the class's defaults, the scene
file's ``render.options.<integrator>`` mapping, then the ``options`` argument of
``render`` (a mapping of overrides, or a whole settings object) -- which is
what ``dcourse render --option KEY=VALUE`` fills. An unknown key is an error
naming where it was found, with the nearest known key ("did you mean"); a key
of a sibling integrator (``num_leapfrog`` given to ``pssmlt``) says whose it is.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields

from diffusion_course.errors import did_you_mean, unknown_key

__all__ = ["IntegratorOptions", "parse_value", "parse_items", "scene_options", "resolve_options"]


# -- validation helpers (messages name the key) ---------------------------------------------

def positive_int(key, v, lo=1):
    """Raise a ``ValueError`` naming ``key`` unless ``v`` is an integer ``>= lo`` (not a bool)."""
    if not isinstance(v, int) or isinstance(v, bool) or v < lo:
        raise ValueError(f"{key}: expected an integer >= {lo}, got {v!r}")


def number(key, v, lo, hi, lo_open=True):
    """Raise a ``ValueError`` naming ``key`` unless ``v`` is a number in ``(lo, hi]`` (``[lo, hi]``
    when not ``lo_open``)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
            (lo < v if lo_open else lo <= v) and v <= hi):
        raise ValueError(f"{key}: expected a number in {'(' if lo_open else '['}{lo}, {hi}], got {v!r}")


def choice(key, v, allowed):
    """Raise a ``ValueError`` naming ``key`` (and the nearest allowed word) unless ``v`` is allowed."""
    if v not in allowed:
        raise ValueError(f"{key}: expected one of {', '.join(map(repr, allowed))}, got {v!r}"
                         f"{did_you_mean(v, allowed) if isinstance(v, str) else ''}")


def boolean(key, v):
    """Raise a ``ValueError`` naming ``key`` unless ``v`` is ``True`` or ``False``."""
    if not isinstance(v, bool):
        raise ValueError(f"{key}: expected true or false, got {v!r}")


@dataclass(frozen=True)
class IntegratorOptions:
    """Base of the settings classes. ``ONLY`` maps a field to the integrators it applies to
    (a class shared by several integrators); fields not in it apply to all of them."""

    ONLY = {}

    @classmethod
    def from_dict(cls, d, where: str = "options", integrator: str | None = None,
                  base: "IntegratorOptions | None" = None):
        """Settings from a mapping over ``base`` (default: the defaults). Unknown keys, and keys
        of a sibling integrator (``integrator`` given), are errors naming ``where.key``; so are
        bad values."""
        if d is None:
            d = {}
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected a mapping of settings, got {type(d).__name__}")
        names = [f.name for f in fields(cls)]
        own = [n for n in names if integrator is None or integrator in cls.ONLY.get(n, (integrator,))]
        for key in d:
            if key not in names:
                raise unknown_key(where, key, own, "setting")
            only = cls.ONLY.get(key)
            if integrator is not None and only is not None and integrator not in only:
                raise ValueError(f"{where}.{key}: a setting of {' and '.join(only)}, not of {integrator}")
        start = {} if base is None else dataclasses.asdict(base)
        try:
            return cls(**{**start, **d})
        except ValueError as err:
            raise ValueError(f"{where}.{err}" if where else str(err)) from None

    def replace(self, **changes):
        """A copy with ``changes`` (validated), e.g. command-line overrides."""
        return type(self).from_dict(changes, "", base=self)


# -- reading settings ------------------------------------------------------------------------

def parse_value(text: str):
    """A command-line value: ``true`` / ``false``, an int, a float (``1e-4`` too), else the string."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_items(items, flag: str = "--option") -> dict:
    """``["key=value", ...]`` to ``{key: value}`` (values by :func:`parse_value`)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def scene_options(d, registry: dict, where: str = "render.options") -> dict:
    """A scene file's ``render.options`` mapping ``{integrator: {key: value}}`` validated into
    ``{integrator: settings object}``; ``registry`` the integrators (``film.INTEGRATORS``)."""
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping from integrator names to settings, "
                         f"got {type(d).__name__}")
    takes = sorted(n for n, integ in registry.items() if integ.options is not None)
    out = {}
    for name, settings in d.items():
        if name not in takes:
            if name in registry:
                raise ValueError(f"{where}.{name}: the integrator {name} takes no settings")
            raise unknown_key(where, name, takes, "integrator")
        out[name] = registry[name].options.from_dict(settings, f"{where}.{name}", name)
    return out


def resolve_options(integ, given=None, scene=None):
    """The settings object integrator ``integ`` runs with (``None`` if it takes none).

    ``given``: ``None`` (the scene's ``render.options`` entry, else the defaults), a mapping
    of overrides over that, or a settings object (an object of a parent class, e.g.
    ``MCMCOptions`` for ``mmlt``, is extended with the defaults of the rest). An integrator
    that takes no settings ignores a settings object and refuses a non-empty mapping.
    """
    cls = integ.options
    if cls is None:
        # A settings object is ignored here (one object may go to a loop over integrators);
        # settings given by name are an error: they would silently do nothing.
        if isinstance(given, dict) and given:
            raise ValueError(f"options: the integrator {integ.name} takes no settings")
        if given is not None and not isinstance(given, (dict, IntegratorOptions)):
            raise ValueError(f"options: expected a mapping or a settings object, got {type(given).__name__}")
        return None
    base = (getattr(scene, "options", None) or {}).get(integ.name)
    if given is None:
        return base if base is not None else cls()
    if isinstance(given, dict):
        return cls.from_dict(given, "options", integ.name, base)
    if isinstance(given, cls):
        return given
    if isinstance(given, IntegratorOptions) and issubclass(cls, type(given)):
        return cls(**dataclasses.asdict(given))
    raise ValueError(f"options: expected {cls.__name__} or a mapping of its settings for "
                     f"{integ.name}, got {type(given).__name__}")
