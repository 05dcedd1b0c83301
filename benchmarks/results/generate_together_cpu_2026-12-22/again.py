import numpy as np
from mjx_dlo import data
g = data.Generation(mode=1, impl="warp", scene="implicit_2ms_warp_fused_tol1e-4")
data.generate("/tmp/tog/warp/again1", g, 2, envs=2, quiet=True)
a, b, c = (data.load(f"/tmp/tog/warp/{d}") for d in ("alone1", "again1", "together1"))
print("alone vs alone again: max |features| diff", float(np.abs(a.features - b.features).max()))
print("alone again vs together:", float(np.abs(b.features - c.features).max()))
