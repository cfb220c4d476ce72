"""What a frozen encoder represents: probing networks and input saliency (paper section 5, figures 6, 7a-b).

    inp = load_analysis_input(store, 12)                    # the encoder and the data it is analysed on
    metrics = probe(inp, "state", probe_config("state"), run)   # logs to `run`, an open store run
    saliency(inp, run, saliency_frames(inp, 8), out_dir="reports/saliency")

The run layer (tarp_core.runs.probe, tarp_core.runs.saliency) opens the runs, resolves the suite's
defaults and passes them in; `probe_summary(store, run_id)` and `saliency_summary` read a run back.
Modules: `inputs` (the encoder and the episodes it is analysed on), `probe` (state regression and
background classification on features computed once), `saliency` (mean absolute input gradient).
"""

from tarp_core.analysis.inputs import AnalysisInput, load_analysis_input, split_episodes
from tarp_core.analysis.probe import (PROBE_DEFAULTS, TARGETS, ProbeSplit, probe, probe_config, probe_run_config,
                                      probe_split, probe_summary, train_probe)
from tarp_core.analysis.saliency import (SALIENCY_TARGET, choose_frames, saliency, saliency_config, saliency_frames,
                                         saliency_maps, saliency_summary)

__all__ = ["AnalysisInput", "load_analysis_input", "split_episodes", "PROBE_DEFAULTS", "TARGETS", "ProbeSplit",
           "probe", "probe_config", "probe_run_config", "probe_split", "probe_summary", "train_probe",
           "SALIENCY_TARGET", "choose_frames", "saliency", "saliency_config", "saliency_frames", "saliency_maps",
           "saliency_summary"]
