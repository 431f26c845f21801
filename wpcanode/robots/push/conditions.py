"""The pushing robot's context: where the box's internal weight is (the hidden centre of mass), per
world, as a condition of the scene ([conditions.<name>]) or an inline form. ``--com`` (the CLI's name
for it) takes:

  training | moderate | extreme | time_varying | disturbance   the paper's test conditions
  train                  the training placements (d_0 drawn per episode from 0, 1.8, 3.6 cm)
  centred                the weight at the centre (what the Fixed NODE assumes)
  com:X                  the weight X cm from the centre (+ towards the box's +x end)
  com:A,B,...            d_0 drawn per episode from these (cm)
  com:LO:HI              d_0 uniform in [LO, HI] cm
  com:X>Y@K              X cm from the centre, then Y cm from push K on (a weight that moves)
  FORM/A                 any com: form with the weight A cm across the long axis (toward the box's +y; the
                         models' e is the long-axis position only, so this is a context they never saw)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ...core.config import ConfigError
from ...kernels.push.world import MAX_CHOICES, MAX_KICKS
from .scene import ConditionConfig, PushScene, offset_problem

SPEC_FORMS = (
    "training | moderate | extreme | time_varying | disturbance (the paper's) | train | centred | com:X | "
    "com:A,B,... | com:LO:HI | com:X>Y@K (cm; from push K), each with /A for the weight A cm across the long axis"
)


@dataclass(frozen=True)
class Condition:
    """A parsed context spec."""

    text: str
    config: ConditionConfig

    def row(self) -> tuple[np.ndarray, int, np.ndarray, int, np.ndarray, float]:
        """The kernels' per-world inputs (m): choices (MAX_CHOICES,), how many (0: uniform in the first
        two), after range (2,), switch step, kicks (MAX_KICKS,), the offset across the long axis."""
        c = self.config
        choices = np.zeros(MAX_CHOICES, np.float32)
        values = c.com or c.com_range
        choices[: len(values)] = np.asarray(values) / 100.0
        after = np.asarray(c.after or (0.0, 0.0), np.float32) / 100.0
        kicks = np.full(MAX_KICKS, -1, np.int32)
        kicks[: len(c.kicks)] = c.kicks
        return choices, len(c.com), after, c.switch_step, kicks, c.across / 100.0


def parse_condition(spec: str, scene: PushScene) -> Condition:
    """A --com spec; ConfigError naming the forms."""
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"--com {spec!r}: expected one of {SPEC_FORMS}")
    if spec in scene.conditions:
        return Condition(spec, scene.conditions[spec])
    if not spec.startswith("com:"):
        raise ConfigError(f"--com {spec!r}: unknown condition; expected one of {SPEC_FORMS}")
    body, slash, across_text = spec[4:].partition("/")
    try:
        across = float(across_text) if slash else 0.0
        if ">" in body:
            first, _, rest = body.partition(">")
            then, at, step = rest.partition("@")
            if not at or not step.strip().isdigit():
                raise ValueError("expected com:X>Y@K with K a push index >= 0")
            y = float(then)
            config = ConditionConfig(com=(float(first),), switch_step=int(step), after=(y, y))
        elif ":" in body:
            lo, hi = (float(v) for v in body.split(":"))
            config = ConditionConfig(com_range=(lo, hi))
        else:
            config = ConditionConfig(com=tuple(float(v) for v in body.split(",")))
        config = dataclasses.replace(config, across=across)
    except ValueError as err:
        raise ConfigError(f"--com {spec!r}: {err}; expected one of {SPEC_FORMS}") from None
    problem = offset_problem(config, scene)
    if problem:
        raise ConfigError(f"--com {spec!r}: {problem}")
    return Condition(spec, config)
