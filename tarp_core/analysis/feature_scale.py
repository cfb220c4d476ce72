"""What a frozen encoder's features look like to the SAC that transfers them.

Probes standardise features before they fit (tarp_core.analysis.probe), so they see through scale;
SAC's networks take the features as they are. `feature_scale(features)` of features (N, D) of N
frames:

- rms: the root mean square of the values, the scale the critic's first layer sees;
- std: the median over the D dimensions of the std across frames, the part of it that varies;
- std_over_rms: the share of the scale that varies (near 0: every frame gives nearly one vector);
- directions: exp of the entropy of the principal components' shares of the variance; 1 = the
  features vary along one direction only, D = equally along all D.

scripts/feature_scale.py prints them for a store's encoders on a dataset's frames.
"""

from typing import Dict

import numpy as np


def feature_scale(features: np.ndarray) -> Dict[str, float]:
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or len(features) < 2:
        raise ValueError(f"features must be (N >= 2, D), got shape {features.shape}")
    variance = np.linalg.svd(features - features.mean(0), compute_uv=False) ** 2
    shares = variance[variance > 0] / variance.sum()
    rms = float(np.sqrt(np.mean(features ** 2)))
    std = float(np.median(features.std(0)))
    return {"rms": rms, "std": std, "std_over_rms": std / rms if rms else 0.0,
            "directions": float(np.exp(-(shares * np.log(shares)).sum()))}
