#!/usr/bin/env bash
# The device check (issue 25): on a machine with an accelerator, a bare image without network,
# run the jitted training there and print env-steps/s. Under 8 minutes.
#
#   bash benchmarks/device_check.sh            # from the repository root
#
# 1. Dependencies: used as installed when `import jax, flax, optax, chex` works; otherwise
#    installed from the wheels in $M2H_WHEELS (default benchmarks/device_wheels/, made here with
#    `pip download -d benchmarks/device_wheels "jax[cuda12]" flax optax chex orbax-checkpoint
#    scipy trimesh tqdm tensorboardX matplotlib --python-version 3.11 --only-binary=:all:` and
#    carried along), never from the network. The project runs from the source tree.
# 2. Prints the backend, its devices and which conv formulation nets.impl=auto picks there.
# 3. Smoke training: three chunks of the smoke preset (f_B/f_M frozen, rollout, PPO, f_R) on
#    the benchmark's synthetic world, with finite parameters asserted.
# 4. benchmarks/train_throughput.py, cpu then paper preset: env-steps/s, compile time,
#    fraction of the device's own matmul peak, and the pretraining step.
# Everything it prints also lands in ${OUT:-/tmp}/device_check.log.
set -euo pipefail
cd "$(dirname "$0")/.."
LOG="${OUT:-/tmp}/device_check.log"
exec > >(tee "$LOG") 2>&1
PY="${PYTHON:-python3}"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
START=$(date +%s)
stamp() { echo "[$(( $(date +%s) - START )) s] $*"; }

if ! "$PY" -c "import jax, flax, optax, chex, scipy, trimesh, tqdm, tensorboardX" 2>/dev/null; then
  WHEELS="${M2H_WHEELS:-benchmarks/device_wheels}"
  if [ ! -d "$WHEELS" ]; then
    echo "device_check: jax/flax/optax/chex are not installed and there is no wheel folder" \
         "$WHEELS (see the header of this script); nothing to run" >&2
    exit 3
  fi
  stamp "installing from $WHEELS (no index)"
  "$PY" -m pip install --quiet --no-index --find-links "$WHEELS" \
    "jax[cuda12]" flax optax chex orbax-checkpoint scipy trimesh tqdm tensorboardX matplotlib
fi

stamp "backend"
"$PY" - <<'EOF'
import jax
from m2h_jax.nets.layers import choose_impl
print(f"jax {jax.__version__}, backend {jax.default_backend()}, devices {jax.devices()}")
print(f"nets.impl=auto runs {choose_impl('auto')!r} convolutions here")
EOF

stamp "smoke training on the synthetic world"
"$PY" - <<'EOF'
import dataclasses, sys, time
sys.path[:0] = ["tests", "benchmarks"]
import jax
from train_throughput import world
from m2h_jax.config import load_config
from m2h_jax.rl import cyclic, learners
from m2h_jax.rl import pretrain as pt
from m2h_jax.runs import PRESETS

cfg = load_config(None, (), base_overrides=PRESETS["smoke"])
spec = learners.spec_from_config(cfg, "near", cfg.nets)
banks = world(cfg.render.width)
st = pt.init_separators(jax.random.PRNGKey(0), cfg.nets, pt.make_optimizer(1e-3, 1e-5))
seps = pt.SeparatorState(params=st.params, batch_stats=st.batch_stats, opt_state=None,
                         step=st.step)
init, chunk = cyclic.make_train(spec)
state = init(jax.random.PRNGKey(1), seps, banks)
for i in range(3):
    t = time.perf_counter()
    state, m = chunk(state, jax.random.PRNGKey(2), seps, banks)
    m = jax.device_get(m)
    steps = spec.ppo.chunk_updates * spec.rollout * spec.num_envs
    print(f"chunk {i}: {time.perf_counter() - t:.1f} s ({steps} env steps), loss {m['loss']:.4f}, "
          f"refiner_loss {m['refiner_loss']:.4f}, all_finite {m['all_finite']:.0f}")
    assert m["all_finite"] == 1.0, "non-finite parameters"
print("device of the parameters:", jax.tree.leaves(state.policy.params)[0].devices())
EOF

# One preset per call, each under its own limit, so the cpu figure prints even if the paper
# preset's compile runs long.
stamp "train_throughput, cpu preset"
timeout 200 "$PY" benchmarks/train_throughput.py --presets cpu --chunks 2 || echo "(cpu: exit $?)"
stamp "train_throughput, paper preset"
timeout 150 "$PY" benchmarks/train_throughput.py --presets paper --chunks 1 || echo "(paper: exit $?)"
stamp "done"
