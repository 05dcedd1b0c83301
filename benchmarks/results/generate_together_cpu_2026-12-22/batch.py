import numpy as np
from mjx_dlo import data
g = data.Generation(mode=1, impl="warp", scene="implicit_2ms_warp_fused_tol1e-4")
data.generate("/tmp/tog/warp/six1", g, 2, envs=6, quiet=True)
a, b, c = (data.load(f"/tmp/tog/warp/{d}") for d in ("alone1", "six1", "together1"))
print("alone (2 envs) vs alone (6 envs):", float(np.abs(a.features - b.features[:2]).max()))
print("alone (6 envs) vs together (6 envs):", float(np.abs(b.features[:2] - c.features).max()))
