"""Does jax's GPU profiler survive the trace options issue 5's trace uses, without MuJoCo Warp?
A jitted scan that XLA runs partly as CUDA graphs (command buffers) is traced under each setting,
each in its own process (a segfault ends only its own row). Prints a JSON line per setting: the
exit status, the traced call's seconds against the untraced one's, and the device events."""
import json
import os
import subprocess
import sys
import time

SETTINGS = {"default": {}, "host1": {"level": 1}, "graph": {"graph": True}, "graph_host1": {"graph": True, "level": 1}}


def child(name: str) -> None:
    import jax
    import jax.numpy as jnp
    from jax.profiler import ProfileData

    cfg = SETTINGS[name]

    @jax.jit
    def f(x):
        def body(c, _):
            c = jnp.tanh(c @ c.T * 1e-3) + jnp.sin(c) * 0.5
            return c, c.sum()
        return jax.lax.scan(body, x, None, length=int(os.environ.get("STEPS", "3000")))

    x = jnp.ones((64, 64))
    jax.block_until_ready(f(x))
    t0 = time.perf_counter()
    jax.block_until_ready(f(x))
    untraced = time.perf_counter() - t0
    opts = jax.profiler.ProfileOptions()
    opts.python_tracer_level = 0
    if "level" in cfg:
        opts.host_tracer_level = cfg["level"]
    if jax.devices()[0].platform == "gpu":  # profile_step.py's options, copied: it imports mjx_dlo, hence mujoco
        adv = {"gpu_max_activity_api_events": 1 << 25, "gpu_max_callback_api_events": 1 << 25,
               "gpu_max_annotation_strings": 1 << 22}
        if cfg.get("graph"):
            adv["gpu_enable_cupti_activity_graph_trace"] = True
        opts.advanced_configuration = adv
    out = f"/tmp/cupti/{name}"
    t0 = time.perf_counter()
    with jax.profiler.trace(out, profiler_options=opts):
        jax.block_until_ready(f(x))
        traced = time.perf_counter() - t0
    export = time.perf_counter() - t0 - traced
    pb = [os.path.join(r, n) for r, _, fs in os.walk(out) for n in fs if n.endswith(".xplane.pb")]
    planes = {}
    for p in ProfileData.from_file(pb[0]).planes:
        planes[p.name] = sum(sum(1 for _ in line.events) for line in p.lines)
    print(json.dumps({"setting": name, "device": jax.devices()[0].device_kind, "untraced_s": round(untraced, 4),
                      "traced_s": round(traced, 4), "export_s": round(export, 2), "events": planes}), flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        child(sys.argv[1])
        sys.exit(0)
    for name in SETTINGS:
        env = dict(os.environ, PYTHONFAULTHANDLER="1")
        try:
            r = subprocess.run([sys.executable, __file__, name], capture_output=True, text=True, env=env, timeout=60)
        except subprocess.TimeoutExpired:
            print(json.dumps({"setting": name, "rc": "timeout after 60 s"}), flush=True)
            continue
        line = [s for s in r.stdout.splitlines() if s.startswith("{")]
        print(line[0] if line else json.dumps({"setting": name, "rc": r.returncode,
                                               "stderr_tail": r.stderr[-600:]}), flush=True)
