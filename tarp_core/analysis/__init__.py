"""What a frozen encoder represents: probing networks and input saliency (paper section 5, figures 6, 7a-b).

    result = probe(store, encoder=12, target="state")        # a run of kind "probe"
    result = saliency(store, encoder=12, frames=8)           # PNG + raw maps, artifacts of a probe run

Modules: `inputs` (the encoder and the episodes it is analysed on), `probe` (state regression and
background classification on features computed once), `saliency` (mean absolute input gradient).
"""

from tarp_core.analysis.inputs import AnalysisInput, load_analysis_input, split_episodes
from tarp_core.analysis.probe import PROBE_DEFAULTS, TARGETS, probe, probe_config, train_probe
from tarp_core.analysis.saliency import SALIENCY_TARGET, choose_frames, saliency, saliency_maps

__all__ = ["AnalysisInput", "load_analysis_input", "split_episodes", "PROBE_DEFAULTS", "TARGETS", "probe",
           "probe_config", "train_probe", "SALIENCY_TARGET", "choose_frames", "saliency", "saliency_maps"]
