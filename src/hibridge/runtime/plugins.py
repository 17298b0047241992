"""Adapters of the user's own on the command line: ``--perception my_pkg.asr:MyPerception``,
``--generation my_pkg.nlg:MyGenerator``, ``--robot-adapter my_pkg.robot:MyRobot``.

A spec is ``module:attribute`` (the syntax of a Python entry point), imported when the command
starts, so a typo fails at once with what to do, not at the first turn. The attribute is a
class or any factory: a perception's is called with no argument, a generator's with the
scenario name, a robot's with the session's participants (what :func:`hibridge.runtime.server
.create_app` takes). The module must be importable: installed, or on ``PYTHONPATH``.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from typing import Any, TypeVar

from hibridge.errors import ConfigError, HibridgeError, PluginError

T = TypeVar("T")
_SPEC = re.compile(r"^(?P<module>[\w.]+):(?P<attr>[\w.]+)$")


def is_adapter_spec(spec: str) -> bool:
    """Whether ``spec`` has the ``module:attribute`` form (else it names a built-in or a
    directory)."""
    return _SPEC.match(spec) is not None


def load_adapter(spec: str, option: str) -> Callable[..., Any]:
    """The class or factory ``spec`` (``module:attribute``) names, for ``option``
    (``--perception``): a ConfigError saying what is wrong and what to do if the module cannot
    be imported, lacks the attribute or the attribute cannot be called."""
    m = _SPEC.match(spec)
    if m is None:
        raise ConfigError(f"{option} {spec!r}: expected module:attribute, e.g. "
                          "my_package.adapters:MyAdapter")
    module, attr = m.group("module"), m.group("attr")
    try:
        obj: Any = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name is not None and module.startswith(e.name) and \
                module[len(e.name):len(e.name) + 1] in ("", "."):
            raise ConfigError(f"{option} {spec!r}: no module named {e.name!r}; install the "
                              "package that has it, or add its directory to PYTHONPATH"
                              ) from None
        raise ConfigError(f"{option} {spec!r}: importing {module!r} failed: {e}") from e
    except Exception as e:  # noqa: BLE001 - the user's module: whatever its import raises
        raise ConfigError(f"{option} {spec!r}: importing {module!r} failed: "
                          f"{type(e).__name__}: {e}") from e
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(f"{option} {spec!r}: module {module!r} has no {attr!r}"
                              ) from None
    if not callable(obj):
        raise ConfigError(f"{option} {spec!r}: {attr!r} is not a class or a factory (it "
                          f"is of type {type(obj).__name__})")
    return obj  # type: ignore[no-any-return]


def user_call(who: str, fn: Callable[[], T], when: str = "") -> T:
    """``fn()``, a call into the user's code (``who``: how the error names it): anything but
    a hibridge error it raises becomes a ``PluginError`` (the CLI prints one line, the
    service answers 502 and applies nothing)."""
    try:
        return fn()
    except HibridgeError:
        raise
    except Exception as e:  # noqa: BLE001 - the user's code
        raise PluginError(who, f"raised {type(e).__name__}{when}: {e}") from e


def make_adapter(spec: str, option: str, factory: Callable[..., Any], *args: Any,
                 needs: str | tuple[str, ...]) -> Any:
    """``factory(*args)``, checked: it must not raise and must give an object with the
    method(s) ``needs`` (``perceive``, ``generate``, the robot's four); else a
    ``PluginError`` naming it (the CLI prints it as one line at start-up, the service answers
    502 when a session needs one)."""
    who = f"{option} {spec!r}"
    adapter = user_call(who, lambda: factory(*args), " when made")
    missing = [n for n in ((needs,) if isinstance(needs, str) else needs)
               if not callable(getattr(adapter, n, None))]
    if missing:
        raise PluginError(who, f"made a {type(adapter).__name__}, which has no "
                               f"{', '.join(f'{n}()' for n in missing)} method"
                               f"{'s' if len(missing) > 1 else ''}")
    return adapter


def adapter_factory(spec: str, option: str, needs: str | tuple[str, ...],
                    probe: tuple[Any, ...] | None = ()) -> Callable[..., Any]:
    """A factory of the user's adapters ``spec`` names (:func:`make_adapter` per call). With
    ``probe`` (the arguments of the first call, e.g. the scenario name), one is made now, so
    a typo or a failing constructor stops the command at start-up, and it is the one the
    first call with those arguments gets (a constructor that loads a model runs once, not
    twice); ``None`` makes none now (a robot is made when a session has its people)."""
    factory = load_adapter(spec, option)
    ready = [] if probe is None else [(probe, make_adapter(spec, option, factory, *probe,
                                                           needs=needs))]

    def make(*args: Any) -> Any:
        if ready and ready[0][0] == args:
            return ready.pop()[1]
        return make_adapter(spec, option, factory, *args, needs=needs)

    return make
