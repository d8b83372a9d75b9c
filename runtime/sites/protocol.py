"""The contract every site keeps, under either clock.

A site is a step function pure of I/O: `step(state, k, inputs) -> (state, outputs)`. It reads
only its arguments and its own immutable parameters, and returns a new state instead of
changing the old one, so the lockstep runner can step it again from the same state (the
zero-delay reference iterates each step to a fixed point) and the real-time runner can run the
very same code against the wall clock.

`inputs` is a tuple of floats in the order of `input_names`: the receiver instances of the
coupling values it gets (and, for a rig site, its device's readback). `outputs` is a tuple in
the order of `output_names`: the values its links send and its own signals, all recorded.
`derive` adds, after the run, signals that follow from the recorded ones (fuel rate, losses).

A site that drives a device (`RigSite`) also names the inputs its device's readback fills
(`device_inputs`), the outputs that go to the device as set points (`setpoints`) and what the
device reads before its first exchange (`device_rest`).

A site whose state lives outside Python (an FMU's) cannot be stepped twice from the same
state for free: its `step` goes forward only, and it offers `repeatable_step`, which the
zero-delay reference's fixed-point loop calls instead (it may be called again from the same
state at the same k, at the cost of saving and restoring that state). A model that fails a
step raises `StepFailed`: the run ends there, with that line as its reason.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from idhil.bridges.errors import IdhilError


class Site(Protocol):
    name: str
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    steps: int  # how many steps a run of this site lasts
    dt: float

    def initial_state(self) -> Any: ...

    def rest(self) -> dict[str, float]:
        """Values a receiver holds of this site's outputs before the first sample arrives."""
        ...

    def step(self, state: Any, k: int, inputs: tuple[float, ...]) -> tuple[Any, tuple[float, ...]]:
        ...

    def derive(self, outputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Signals computed from the recorded outputs after the run (vectorised), kept out of
        the step because nothing during the run depends on them."""
        ...


@runtime_checkable
class RigSite(Site, Protocol):
    device_inputs: tuple[str, ...]
    setpoints: tuple[str, ...]

    def device_rest(self) -> tuple[float, ...]:
        """What the device reads before its first exchange."""
        ...


class StepFailed(IdhilError):
    """A site's model could not do a step (an FMU's doStep failed): the run cannot go on."""


def drives_device(site: Site) -> bool:
    return isinstance(site, RigSite)


def repeatable_step(site: Site) -> Any:
    """The step function that may be called again from the same state within one step k."""
    return getattr(site, "repeatable_step", site.step)
