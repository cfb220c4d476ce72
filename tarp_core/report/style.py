"""The paper's figure style, in one place for every plot of the report.

Method families keep their hue: task-induced methods (tarp-*, policy-bc) blue, unsupervised ones (atc,
vae, pred-o, pred-r+o) green, baselines (scratch, oracle, policy-transfer) grey; the members of a family
differ by lightness and dash pattern, so every method stays distinguishable in one figure (and in
grey print). A method has one colour and one dash in every figure; its variants keep them and add a
marker (a finetuned encoder circles, another downstream algorithm triangles, both squares); a data
variant of the pretraining is a shade of the method's colour. Methods from outside (an encoder file,
a plug-in) take further hues in turn.
"""

import re
from typing import Sequence

# Method families, in the order figures and tables list them.
TASK_INDUCED = "task-induced"
UNSUPERVISED = "unsupervised"
BASELINE = "baseline"
OTHER = "other"
FAMILY_ORDER = (TASK_INDUCED, UNSUPERVISED, BASELINE, OTHER)
TASK_INDUCED_METHODS = {"policy-bc"}  # besides every tarp-* method
UNSUPERVISED_METHODS = {"atc", "vae", "pred-o", "pred-r+o"}
BASELINE_METHODS = {"scratch", "oracle", "policy-transfer"}

# Fixed colours for the methods we know, so a method looks the same in every figure: one hue per family,
# members from dark to light.
KNOWN_COLOURS = {
    "tarp-cql": "#17307A",
    "tarp-bc": "#0F52BA",      # the paper's sapphire
    "policy-bc": "#4A7BA6",
    "tarp-v+bc": "#4C8BE0",
    "tarp-v": "#74B3EC",
    "tarp-bisim": "#A9CCF5",
    "vae": "#1B5E35",
    "atc": "#2E8B57",
    "pred-o": "#4FB377",
    "pred-r+o": "#96D4AC",
    "oracle": "#3D3D3D",
    "scratch": "#7F7F7F",
    "policy-transfer": "#B5B5B5",
}
# Further colours per family, handed out in order to methods without a fixed colour.
SPARE_COLOURS = {
    TASK_INDUCED: ("#004C99", "#4169E1", "#89CFF0", "#1F3A93"),
    UNSUPERVISED: ("#0E3B20", "#3FA066", "#6CC08F", "#B9E4C8"),
    BASELINE: ("#262626", "#9A9A9A", "#CFCFCF"),
    OTHER: ("#D62728", "#FF7F0E", "#E377C2", "#BCBD22", "#17BECF"),
}
# Dash patterns (on, off, ... in points) a family's members take in turn: solid, dashed, dotted, dash-dot,
# long dashes, dash-dot-dot. The known methods hold fixed places, so each keeps its dash in every figure.
MEMBER_DASHES = ((), (6, 2), (1.2, 1.6), (6, 2, 1.2, 2), (12, 3), (6, 1.6, 1.2, 1.6, 1.2, 1.6))
KNOWN_DASHES = {"tarp-bc": 0, "tarp-v": 1, "tarp-cql": 2, "tarp-bisim": 3, "tarp-v+bc": 4, "policy-bc": 5,
                "atc": 0, "vae": 1, "pred-o": 2, "pred-r+o": 3,
                "scratch": 0, "oracle": 1, "policy-transfer": 2}
VARIANT_MARKERS = {"finetuned": "o", "algo": "^", "both": "s"}  # the marks of a method's variants
BAND_ALPHA = 0.2    # the 95% t band under each mean curve
LINE_WIDTH = 2.0
DEFAULT_SIZE_PX = (960, 600)
DEFAULT_DPI = 120

# Label variants: "tarp-bc (sqil, finetuned)" is tarp-bc trained with SQIL on a finetuned encoder.
FINETUNED = "finetuned"
FINETUNE_SUFFIX = f" ({FINETUNED})"
# Each suite trains exactly one of these by default (SAC on continuous, PPO on discrete actions; the
# transfer refuses the other), so a run that records either one used its suite's default.
DEFAULT_ALGOS = {"sac", "ppo"}


# The protocol variants that are not the default (issue 33): a frozen encoder's raw features
# (tarp_core.runs.transfer.features), an encoder trained by RL without the random shift (sac.augment = none).
RAW = "raw"
NO_SHIFT = "no shift"


def variant_label(method: str, algo=None, finetune: bool = False, raw: bool = False, no_shift: bool = False) -> str:
    """The label a run is grouped and drawn under: the method, plus what differs from the default."""
    parts = []
    if algo and str(algo) not in DEFAULT_ALGOS:
        parts.append(str(algo))
    if finetune:
        parts.append(FINETUNED)
    if raw:
        parts.append(RAW)
    if no_shift:
        parts.append(NO_SHIFT)
    return f"{method} ({', '.join(parts)})" if parts else method


def with_data_variant(label: str, variant) -> str:
    """A recipe's variant of the pretraining data appended to a label: 'tarp-bc [random]'."""
    return f"{label} [{variant}]" if variant else label


def split_data_variant(label: str) -> tuple:
    """'tarp-bc (finetuned) [random]' -> ('tarp-bc (finetuned)', 'random'); no variant -> (label, None)."""
    label = label or ""
    if label.endswith("]") and " [" in label:
        rest, variant = label[:-1].rsplit(" [", 1)
        return rest, variant
    return label, None


def split_label(label: str) -> tuple:
    """'tarp-bc (sqil, finetuned)' -> ('tarp-bc', 'sqil' or None, finetuned?); a data variant is ignored."""
    label = split_data_variant(label)[0]
    if not label.endswith(")") or " (" not in label:
        return label, None, False
    method, inside = label[:-1].rsplit(" (", 1)
    parts = [p.strip() for p in inside.split(",")]
    finetune = FINETUNED in parts
    others = [p for p in parts if p not in (FINETUNED, RAW, NO_SHIFT)]
    return method, (", ".join(others) or None), finetune


def base_method(label: str) -> str:
    return split_label(label)[0]


def method_family(method: str) -> str:
    """task-induced (tarp-*, policy-bc), unsupervised (atc, vae, pred-*), baseline, or other."""
    method = base_method(method or "")
    if method.startswith("tarp") or method in TASK_INDUCED_METHODS:
        return TASK_INDUCED
    if method in UNSUPERVISED_METHODS or method.startswith("pred-"):
        return UNSUPERVISED
    if method in BASELINE_METHODS:
        return BASELINE
    return OTHER


def _natural(text: str) -> tuple:
    """'9 tasks' before '15 tasks': numbers compare as numbers."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text or ""))


def label_key(label: str) -> tuple:
    """Sort key: family, method, then the default variant before the others, data variants in order."""
    method, algo, finetune = split_label(label or "")
    variant = split_data_variant(label or "")[1]
    return (FAMILY_ORDER.index(method_family(method)), method, algo or "", finetune, _natural(variant or ""),
            label or "")


def legend_order(labels: Sequence[str]) -> list:
    """Task-induced first, then unsupervised, then baselines, others; alphabetical inside each,
    a method's variants right after it."""
    return sorted(labels, key=label_key)


def assign_colours(labels: Sequence[str]) -> dict:
    """label -> colour; variants of one method share its colour, unknown methods take spares in order."""
    colours, spare_used = {}, {f: 0 for f in FAMILY_ORDER}
    for method in sorted({base_method(l) for l in labels}):
        if method in KNOWN_COLOURS:
            colours[method] = KNOWN_COLOURS[method]
        else:
            family = method_family(method)
            spares = SPARE_COLOURS[family]
            colours[method] = spares[spare_used[family] % len(spares)]
            spare_used[family] += 1
    # Data variants of one method (a recipe's pretraining data) get shades of its colour, in order.
    variants = {}
    for label in legend_order(labels):
        variant = split_data_variant(label)[1]
        if variant is not None:
            variants.setdefault(base_method(label), [])
            if variant not in variants[base_method(label)]:
                variants[base_method(label)].append(variant)
    out = {}
    for label in labels:
        method, variant = base_method(label), split_data_variant(label)[1]
        if variant is None or len(variants.get(method, [])) < 2:
            out[label] = colours[method]
        else:
            order = variants[method]
            out[label] = shade(colours[method], order.index(variant) / (len(order) - 1))
    return out


def shade(colour: str, amount: float) -> str:
    """`colour` darkened (amount 0) to lightened (amount 1): the spread of a method's data variants."""
    rgb = [int(colour[i:i + 2], 16) / 255 for i in (1, 3, 5)]
    factor = -0.35 + 0.9 * amount  # -0.35: towards black, +0.55: towards white
    mixed = [c + (1 - c) * factor if factor > 0 else c * (1 + factor) for c in rgb]
    return "#" + "".join(f"{round(min(max(c, 0), 1) * 255):02X}" for c in mixed)


def assign_dashes(labels: Sequence[str]) -> dict:
    """label -> matplotlib linestyle: the method's dash pattern (see MEMBER_DASHES); variants share it.
    Methods without a fixed place take the family's free patterns in turn."""
    used = {f: {i for m, i in KNOWN_DASHES.items() if method_family(m) == f} for f in FAMILY_ORDER}
    turn = {f: 0 for f in FAMILY_ORDER}
    place = {}
    for method in sorted({base_method(l) for l in labels}):
        if method in KNOWN_DASHES:
            place[method] = KNOWN_DASHES[method]
            continue
        family = method_family(method)
        free = [i for i in range(len(MEMBER_DASHES)) if i not in used[family]] or list(range(len(MEMBER_DASHES)))
        place[method] = free[turn[family] % len(free)]
        turn[family] += 1
    return {label: _linestyle(MEMBER_DASHES[place[base_method(label)]]) for label in labels}


def _linestyle(dashes: tuple):
    return "-" if not dashes else (0, dashes)


def variant_marker(label: str):
    """The marker of a method's variant (VARIANT_MARKERS), None for the default one."""
    _, algo, finetune = split_label(label)
    if algo and finetune:
        return VARIANT_MARKERS["both"]
    if algo:
        return VARIANT_MARKERS["algo"]
    return VARIANT_MARKERS["finetuned"] if finetune else None


def style_axes(ax) -> None:
    """The grid and spines every figure shares."""
    ax.grid(True, alpha=0.3)
    ax.spines[["top", "right"]].set_visible(False)


def steps_formatter(x, _pos=None) -> str:
    """Axis ticks for environment steps: 50k, 1.5M."""
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"
