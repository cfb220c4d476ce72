"""What a frozen encoder represents: probing networks and input saliency (paper section 5, figures 6, 7a-b).

    run_id = probe(12, "state", store)                      # a run of kind "probe"
    probe_summary(store, run_id)["metrics"]["probe/state_mse"]
    run_id = saliency(12, store, frames=8)                  # PNG + raw maps, artifacts of a probe run

Modules: `inputs` (the encoder and the episodes it is analysed on), `probe` (state regression and
background classification on features computed once), `saliency` (mean absolute input gradient).
"""

from tarp_core.analysis.inputs import AnalysisInput, load_analysis_input, split_episodes
from tarp_core.analysis.probe import (PROBE_DEFAULTS, TARGETS, probe, probe_config, probe_summary,
                                      train_probe)
from tarp_core.analysis.saliency import (SALIENCY_TARGET, choose_frames, saliency, saliency_maps,
                                         saliency_summary)

__all__ = ["AnalysisInput", "load_analysis_input", "split_episodes", "PROBE_DEFAULTS", "TARGETS", "probe",
           "probe_config", "probe_summary", "train_probe", "SALIENCY_TARGET", "choose_frames",
           "saliency", "saliency_maps", "saliency_summary"]
