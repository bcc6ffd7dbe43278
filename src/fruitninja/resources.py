"""What one episode may reuse from the last, and what it must give back when it ends.

Studies run thousands of episodes in one worker process, so two things matter there:

* **The planning plant is reused.** ``NinjaModel`` (the arm and katana alone) is the same for every
  episode of a process and costs about a fifth of an oracle episode to build; planners set its state
  before every use, so one per thread serves every episode (``shared_ninja_model``).
* **The diagram is given back.** In pydrake 1.51 a ``LeafSystem`` written in Python and added to a
  ``DiagramBuilder`` is never freed: its output-port callbacks are bound methods held from C++, which
  Python's garbage collector cannot see, and pydrake's reference-cycle peers tie the builder, the diagram
  and so the whole plant, scene graph and render engine to it. Every episode then leaked its diagram
  (about 2.9 MB with the oracle, 16 MB with the camera). ``release_diagram`` cuts those ties once the
  episode's results are read, so the diagram is freed with the episode's last reference to it.
* **Python systems hold themselves weakly.** A system deriving from ``CollectableLeafSystem`` hands Drake
  callbacks that reach it through a weak reference, so nothing outside its diagram keeps it: it is freed
  with the diagram (a system deriving from ``LeafSystem`` directly stays behind, emptied, about 45 kB).
"""

from __future__ import annotations

import threading
import weakref
from typing import TYPE_CHECKING

from pydrake.systems.framework import Diagram, LeafSystem

if TYPE_CHECKING:
    from fruitninja.planning.ninja import NinjaModel

_PEERS_ATTRIBUTE = "_pydrake_internal_ref_cycle_peers"
"""Where pydrake keeps a system's reference-cycle peers (the builder, the diagram, its ports)."""

_per_thread = threading.local()


def shared_ninja_model(official_arm_model: bool = False, limits: str = "iiwa7") -> NinjaModel:
    """This thread's ``NinjaModel`` with the arm limits named ``limits`` (``fruitninja.models.ARM_LIMITS``),
    built on first use, then reused by every episode of the thread.

    Not thread-safe by itself (it has one planning context), hence one per thread: a Dask worker may run
    several episodes at once in threads of one process.
    """
    from fruitninja.models import arm_limits
    from fruitninja.planning.ninja import NinjaModel

    models = getattr(_per_thread, "ninja_models", None)
    if models is None:
        models = _per_thread.ninja_models = {}
    key = (official_arm_model, limits)
    if key not in models:
        models[key] = NinjaModel(official_arm_model=official_arm_model, limits=arm_limits(limits))
    return models[key]


def release_diagram(diagram: Diagram) -> None:
    """Let ``diagram`` and everything in it be freed once the caller drops its references.

    Call it when nothing will use the diagram, its systems or its contexts again. Drops each subsystem's
    reference-cycle peers, at every level of nesting, and empties the attributes of the systems written in
    Python (they stay alive, empty, a few kB each: pydrake cannot free them; what they held, planners and
    their models, goes).
    """
    for system in diagram.GetSystems():
        if isinstance(system, Diagram):
            # A diagram inside the diagram (the arm's controller) holds its own builder's peers.
            release_diagram(system)
        attributes = getattr(system, "__dict__", None)
        if attributes is None:
            continue
        attributes.pop(_PEERS_ATTRIBUTE, None)
        if not type(system).__module__.startswith("pydrake."):
            attributes.clear()
    getattr(diagram, "__dict__", {}).pop(_PEERS_ATTRIBUTE, None)


def held_weakly(method):
    """A function calling the bound ``method`` through a weak reference to its object, for callbacks that
    Drake keeps outside the ``Declare…`` calls (e.g. a ``ValueProducer``'s)."""
    reference = weakref.WeakMethod(method)

    def call(*args):
        return reference()(*args)

    return call


def _held_weakly(value: object, system: LeafSystem) -> object:
    """``value``, or, when it is a method bound to ``system``, a function that reaches it weakly."""
    if getattr(value, "__self__", None) is not system:
        return value
    return held_weakly(value)


class CollectableLeafSystem(LeafSystem):
    """A ``LeafSystem`` that its diagram can free: its ``Declare…`` calls hand Drake weak callbacks.

    Derive from it instead of ``LeafSystem`` and declare ports and events with bound methods as usual
    (``self.DeclareVectorOutputPort("y", BasicVector(3), self._calc_y)``). A bound method given to Drake
    is held from C++, where Python's garbage collector cannot see it, and keeps its system alive for
    ever; these callbacks reach the method through a ``weakref.WeakMethod`` instead (the diagram keeps the
    system alive while it runs). Closures over ``self`` are not rewritten: pass bound methods.
    """


def _weak_declare(name: str):
    declare = getattr(LeafSystem, name)

    def weakly(self, *args, **kwargs):
        return declare(self, *(_held_weakly(a, self) for a in args),
                       **{key: _held_weakly(value, self) for key, value in kwargs.items()})

    weakly.__name__ = name
    weakly.__doc__ = f"``LeafSystem.{name}``, with methods of this system held weakly."
    return weakly


for _name in (n for n in dir(LeafSystem) if n.startswith("Declare")):
    setattr(CollectableLeafSystem, _name, _weak_declare(_name))
