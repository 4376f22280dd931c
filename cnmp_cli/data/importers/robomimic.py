"""An existing robomimic HDF5 file (or a file of this tool) copied into this layout.

The channels and their roles are the ones ``load_demos`` infers for the file; a plain robomimic file has no
times, so t is the sample index over ``rate_hz``. The file's train/valid masks are kept when it has a
non-empty valid mask; otherwise they are made anew.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.data.format import load_demos, offsets
from cnmp_cli.data.importers.source import RawDemo, ReadOptions, Source

ACTIONS_KEY = "actions"


def open_robomimic(path: Path, options: ReadOptions) -> Source:
    """The demos of a robomimic file as a source of its ``obs/`` keys; ``actions`` become ``Demo.actions``."""
    demo_set = load_demos(path)
    with h5py.File(path, "r") as f:
        has_times = "channels" in f["data"].attrs
    keep_masks = bool(demo_set.masks.get("valid"))
    valid = set(demo_set.masks.get("valid", []))
    params = demo_set.by_role("param")
    starts = offsets(params)
    demos = []
    for demo in demo_set.demos:
        streams = {c.name: demo.obs[c.name] for c in demo_set.channels if c.role != "param"}
        if demo.actions is not None:
            streams[ACTIONS_KEY] = demo.actions.reshape(demo.num_samples, -1)
        constants = {c.name: demo.params[starts[i] : starts[i + 1]] for i, c in enumerate(params)}
        demos.append(
            RawDemo(
                label=f"{path}: {demo.name}",
                t=demo.t if has_times else np.arange(demo.num_samples) / options.rate_hz,
                streams=streams,
                constants=constants,
                scene={**demo.scene, "demo": demo.name},
                split=("valid" if demo.name in valid else "train") if keep_masks else None,
            )
        )
    return Source(
        path=path,
        word="obs key",
        count=len(demos),
        demos=demos,
        task=demo_set.task or {"name": f"robomimic:{path.stem}", "source": str(path)},
        env_args=demo_set.env_args,
        role_hints={c.name: c.role for c in demo_set.channels if c.role != "image"},
        actions_key=ACTIONS_KEY if any(d.actions is not None for d in demo_set.demos) else None,
    )
