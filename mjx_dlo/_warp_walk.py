"""Which Warp modules one MuJoCo Warp step launches, found without running it (`step_modules`).

MuJoCo Warp 3.17 makes most of its step's kernels from factories at the step's first call (one
module each, keyed by the model's sizes and options) and builds each module when it is first
launched, one after another. On one H100 (forty-sixth session,
`benchmarks/results/issue5_h100_2026-12-23f/warp_modules.log`) the preset's first step built 29
such modules in ~18 s in a row, after the eight modules defined at import (built at once in 8.5 s
by `sim.build_warp_modules`). `step_modules` walks `mujoco_warp.step` on one world with every
kernel launch recorded instead of run, so that those modules can be built at once beforehand.

The walk runs the step's Python: its branches on the model's static options are the real step's,
and its branches on device values (`wp.capture_if`, `wp.capture_while`) take every body once, since
no kernel runs to set the condition. Kernels launched over zero threads are not recorded (a real
launch of them loads nothing), and a generic kernel is recorded as the overload its arguments pick,
as a launch would. `wp.get_suggested_block_size`, which loads its kernel's module at the module's
own block size to ask the driver, is recorded at that size. While the walk runs those four Warp
functions are replaced for the walking thread only: another thread's launches (a running step's)
go to Warp as ever. One walk runs at a time.
"""

from __future__ import annotations

import threading

import mujoco

_WALK_LOCK = threading.Lock()


def step_modules(mj_model: mujoco.MjModel, device, contacts: int, constraints: int) -> list[tuple]:
    """(module, block_dim) for every Warp module that one MuJoCo Warp step of `mj_model` launches
    on Warp device `device`, in launch order, each once; `block_dim` as resolved for `device`
    (what `warp.force_load(..., block_dim=)` takes). `contacts` and `constraints` are MuJoCo
    Warp's per-world `naconmax` and `njmax`. The step's arrays are allocated for one world on
    `device`, and nothing is launched."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjwarp
    from warp._src import context

    found: dict[tuple[str, int], tuple] = {}

    def launch(kernel, dim, inputs=(), outputs=(), adj_inputs=(), adj_outputs=(), device=None,
               stream=None, adjoint=False, record_tape=True, record_cmd=False, max_blocks=0,
               block_dim=None):
        target = stream.device if stream is not None else context.runtime.get_device(device)
        if context._normalize_launch_dim(dim)[1] == 0:
            return None
        if kernel.is_generic:
            kernel = kernel.add_overload(kernel.infer_argument_types([*inputs, *outputs]))
        size = context._resolve_launch_block_dim(target, block_dim)
        found.setdefault((kernel.module.name, size), (kernel.module, size))
        return None

    def suggested_block_size(kernel, device=None):
        target = context.runtime.get_device(device)
        size = context._resolve_launch_block_dim(target, None if target.is_cpu else kernel.module.options["block_dim"])
        found.setdefault((kernel.module.name, size), (kernel.module, size))
        return size, 1

    def capture_if(condition, on_true=None, on_false=None, stream=None, **kwargs):
        for body in (on_true, on_false):
            if callable(body):
                body(**kwargs)

    def capture_while(condition, while_body, stream=None, **kwargs):
        if callable(while_body):
            while_body(**kwargs)

    recorders = {"launch": launch, "get_suggested_block_size": suggested_block_size,
                 "capture_if": capture_if, "capture_while": capture_while}
    walker = threading.get_ident()

    def only_here(name, real):
        # Other threads (an XLA program's Warp calls, say) keep the real function.
        def fn(*args, **kwargs):
            return (recorders[name] if threading.get_ident() == walker else real)(*args, **kwargs)
        return fn

    with _WALK_LOCK, wp.ScopedDevice(device):
        model = mjwarp.put_model(mj_model)
        data = mjwarp.make_data(mj_model, nworld=1, naconmax=contacts, njmax=constraints)
        saved = {name: (getattr(wp, name), getattr(context, name)) for name in recorders}
        try:
            for name, (public, private) in saved.items():
                setattr(wp, name, only_here(name, public))
                setattr(context, name, only_here(name, private))  # wp.launch_tiled calls context.launch
            mjwarp.step(model, data)
        finally:
            for name, (public, private) in saved.items():
                setattr(wp, name, public)
                setattr(context, name, private)
    return list(found.values())
