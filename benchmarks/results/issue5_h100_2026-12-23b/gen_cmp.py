"""Device call: the paper preset's three 10,000-episode datasets generated one mode after another
and then together, in one process (this session's comparison; archived with the results)."""
import sys, time, json
from mjx_dlo import data
order = sys.argv[1]
scene = "implicit_2ms_warp_fused_tol1e-4"
gens = {m: data.Generation.of(m, seed=0, impl="warp", scene=scene) for m in (1, 2, 3)}
def sep(tag):
    for m in (1, 2, 3):
        t0 = time.perf_counter(); data.generate(f"/tmp/{tag}/mode{m}", gens[m], 10000, envs=10240, quiet=True)
        print(json.dumps({"how": "separate", "mode": m, "s": round(time.perf_counter() - t0, 1)}), flush=True)
def tog(tag):
    t0 = time.perf_counter()
    data.generate_together([(f"/tmp/{tag}/mode{m}", gens[m]) for m in (1, 2, 3)], 10000, envs=10240, quiet=True)
    print(json.dumps({"how": "together", "s": round(time.perf_counter() - t0, 1)}), flush=True)
for i, how in enumerate(order.split(",")):
    (sep if how == "separate" else tog)(f"g{i}")
