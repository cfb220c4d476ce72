"""TARP-V+BC: multi-source task supervision on one shared encoder (paper section 5).

Steps from dataset files that carry rewards train TARP-V value heads (one per task found
in such files); steps from demonstration-only files train TARP-BC heads (one per task
found in those). Both parts are the TarpV and TarpBC modules themselves, built on the
shared encoder over the subset of tasks they serve; a batch is split by its
`reward_mask` and the loss is the per-sample mean over the whole batch. A part that has
no sample in a batch contributes nothing and logs nothing that step.
"""

import dataclasses
from dataclasses import dataclass
from typing import Dict, Optional, Sequence

import torch

from tarp_core.data.offline import DataInfo
from tarp_core.objectives.base import Objective
from tarp_core.hyperparameters import declare
from tarp_core.objectives.tarp_bc import TarpBC, TarpBCArgs
from tarp_core.objectives.tarp_v import TarpV, TarpVArgs


def restrict_tasks(info: DataInfo, tasks: Sequence[str]) -> DataInfo:
    """`info` as seen by heads serving only `tasks` (task ids renumbered 0..len(tasks)-1)."""
    index = [info.tasks.index(t) for t in tasks]
    return dataclasses.replace(
        info, tasks=tuple(tasks),
        action_mean=None if info.action_mean is None else info.action_mean[index],
        action_counts=None if info.action_counts is None else info.action_counts[index])


@dataclass(frozen=True)
class TarpVBCArgs(TarpBCArgs):
    """tarp-v+bc's keys: tarp-bc's for the BC heads on the demonstration-only files, tarp-v's discount for
    the value heads on the files with rewards."""

    value_gamma: float = declare(TarpVArgs.table()["value.gamma"], key="value.gamma")


class TarpVBC(Objective):
    name = "tarp-v+bc"
    requires = frozenset({"actions"})
    headline = "value/mse"
    Args = TarpVBCArgs
    suite_defaults = {suite: {k: v for k, v in values.items() if k.startswith("bc.")}
                      for suite, values in TarpBC.suite_defaults.items()}

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        config = self.config
        value_tasks = sorted({t for t, r in zip(info.file_tasks, info.file_has_rewards) if r})
        bc_tasks = sorted({t for t, r in zip(info.file_tasks, info.file_has_rewards) if not r})
        self.value = TarpV(config, restrict_tasks(info, value_tasks), encoder=self.encoder)
        self.bc: Optional[TarpBC] = (TarpBC(config, restrict_tasks(info, bc_tasks), encoder=self.encoder)
                                     if bc_tasks else None)
        # global task id -> the part's own head index (-1: that part has no head for the task)
        for part, tasks in (("value", value_tasks), ("bc", bc_tasks)):
            self.register_buffer(f"{part}_index", torch.tensor(
                [tasks.index(t) if t in tasks else -1 for t in info.tasks], dtype=torch.long), persistent=False)

    @classmethod
    def unmet(cls, info: DataInfo) -> Optional[str]:
        if not any(info.file_has_rewards):
            files = ", ".join(info.files)
            verb = "holds" if len(info.files) == 1 else "hold"
            return f"{cls.name} needs rewards in at least one dataset but {files} {verb} demonstrations only"
        return None

    @classmethod
    def data_gamma(cls, config):
        return TarpV.data_gamma(config)

    @property
    def sample_kwargs(self):
        return self.bc.sample_kwargs if self.bc is not None else {}

    def loss(self, batch):
        rewarded = batch.get("reward_mask")
        if rewarded is None:  # every file carries rewards
            rewarded = torch.ones(len(batch["task"]), dtype=torch.bool)
        total, metrics = 0.0, {}
        for part, index, rows in ((self.value, self.value_index, rewarded), (self.bc, self.bc_index, ~rewarded)):
            count = int(rows.sum())
            if part is None or count == 0:
                continue
            sub = _rows(batch, rows)
            sub["task"] = index[sub["task"]]
            loss, part_metrics = part.loss(sub)
            total = total + loss * (count / len(rows))
            metrics.update(part_metrics)
        metrics["v+bc/value_fraction"] = rewarded.float().mean().item()
        return total, metrics


def _rows(batch: Dict[str, torch.Tensor], rows: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {k: v[rows] for k, v in batch.items()}
