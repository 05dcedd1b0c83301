"""CPU check: the three modes generated together (one MJX batch) against each alone."""
import sys, time, numpy as np
from mjx_dlo import data
impl, scene, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
root = f"/tmp/tog/{impl}"
gens = {m: data.Generation(mode=m, impl=impl, scene=scene) for m in (1, 2, 3)}
t0 = time.perf_counter()
for m, g in gens.items():
    data.generate(f"{root}/alone{m}", g, n, envs=n, quiet=True)
t1 = time.perf_counter()
data.generate_together([(f"{root}/together{m}", g) for m, g in gens.items()], n, envs=n, quiet=True)
t2 = time.perf_counter()
for m in gens:
    a, b = data.load(f"{root}/alone{m}"), data.load(f"{root}/together{m}")
    print(m, "max |features| diff [m]", float(np.abs(a.features - b.features).max()),
          "max |state| diff", float(np.abs(a.state - b.state).max()), "ids equal", bool((a.episode == b.episode).all()))
print(f"alone {t1 - t0:.1f} s (compile included), together {t2 - t1:.1f} s (compile included)")
