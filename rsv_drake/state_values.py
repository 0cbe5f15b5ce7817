"""Values for a Drake Context's abstract state that Drake's copies may share.

Drake copies a leaf system's abstract state twice on every unrestricted update (into the scratch
state the handler writes, and back into the Context), and a Python value is copied with
``copy.deepcopy``. A value that is never changed after it is stored (the handler stores a new one
instead) loses nothing when those copies share it, and a frame-sized one then costs no memory
traffic at the update rate.
"""

from __future__ import annotations


class SharedOnCopy:
    """Mixin: ``copy.copy`` and ``copy.deepcopy`` return the object itself.

    Only for values that nothing changes after they are stored: a handler builds a new one.
    """

    __slots__ = ()

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


class SharedDict(SharedOnCopy, dict):
    """A dict for abstract state that nothing changes after it is stored: each handler builds a
    new one (``SharedDict(old)``, then its changes) and stores that, so Drake's copies at the
    update rate share it, frame-sized arrays and all."""
