"""The numbers of the laws, the plant, ``simulate`` and the batch, against values recorded before the
redesign that wrote each law once (commit 0cd4cd2, when a float copy, an array copy and the node's
copy of each law were kept bit-identical by tests).

Each entry of ``data/fingerprints_before_redesign.json`` is a SHA-256 prefix of a whole trajectory
(every state, voltage, command, reference, error and sliding value of 4 s, or 3000 node-path
updates), recorded by the same code as below; -0.0 is folded into 0.0 (the sign of a zero the law
returns at s = 0 exactly is not part of the behaviour). Bit for bit, not to a tolerance: in the
sliding regime a one-ulp change grows to ~1e-8 rad, so equal hashes are the only proof the
arithmetic is the same.

They were recorded with OpenBLAS's Haswell (AVX2) kernels (Zen's give the same bits). The BLAS
enters through scipy's ``expm`` (the ZOH maps) and the observer's design and products; its
AVX-512 (SkylakeX) kernels round those products differently, so on such a machine every
trajectory that goes through them differs from the recording in the last bits although the code
is the same. ``make test`` pins ``OPENBLAS_CORETYPE=Haswell`` where the CPU has AVX2; under
another kernel a fingerprint that differs skips, naming the kernel in use (those that do not go
through the BLAS still match).
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg  # noqa: F401  (loaded, so that its OpenBLAS is the one this process uses)

from flm_core.laws import make_controller
from flm_core.plant import FlexibleLinkPlant, PlantSettings
from flm_core.simulation import simulate
from flm_core.sweep import draw_factors, simulate_batch

#: OpenBLAS kernels under which the recorded bits hold.
RECORDED_KERNELS = frozenset({'Haswell', 'Zen'})


def openblas_kernels() -> set[str]:
    """The kernels (OpenBLAS core names) of the OpenBLAS builds numpy and scipy loaded."""
    kernels = set()
    for package in ('numpy', 'scipy'):
        libs = Path(importlib.util.find_spec(package).origin).parent.with_name(f'{package}.libs')
        for path in libs.glob('libscipy_openblas*.so'):
            library = ctypes.CDLL(str(path))
            for symbol in ('scipy_openblas_get_corename64_', 'scipy_openblas_get_corename'):
                get = getattr(library, symbol, None)
                if get is not None:
                    get.restype = ctypes.c_char_p
                    kernels.add(get().decode().strip())
                    break
    return kernels


KERNELS = openblas_kernels()


def check(key: str, digest: str) -> None:
    """Assert ``digest`` is the recorded one; under other kernels a mismatch skips instead."""
    if digest != RECORDED[key] and not KERNELS <= RECORDED_KERNELS:
        pytest.skip(f'{key}: recorded under OpenBLAS kernels {sorted(RECORDED_KERNELS)}; this process '
                    f'has {sorted(KERNELS) or "no OpenBLAS it can name"} (make test pins '
                    'OPENBLAS_CORETYPE=Haswell)')
    assert digest == RECORDED[key], key


RECORDED = json.loads((Path(__file__).parent / 'data' / 'fingerprints_before_redesign.json').read_text())

SIMULATIONS = {
    'ismc_d': ('ismc', {'disturbance.enabled': True}),
    'csmc': ('csmc', {}),
    'ismc_paper_law': ('ismc', {'law': 'paper', 'disturbance.enabled': True}),
    'ismc_aw': ('ismc', {'voltage_limit': 0.15, 'disturbance.enabled': True}),
    'ismc_noaw': ('ismc', {'voltage_limit': 0.15, 'anti_windup': False}),
    'ismc_bench_amp': ('ismc', {'preset': 'bench', 'amplifier.voltage_limit': 0.15}),
    'csmc_interlock': ('csmc', {'deflection_limit': 0.03, 'initial_state': [0.6, 0.0, 0.0, 0.0]}),
    'csmc_st_d': ('csmc', {'switching': 'super_twisting', 'disturbance.enabled': True}),
    'ismc_bl1': ('ismc', {'switching': 'boundary_layer', 'boundary_layer': 1.0}),
    'ismc_p03_square': ('ismc', {'exponent': 0.3, 'reference.type': 'square'}),
    'ismc_chirp_unc': ('ismc', {'reference.type': 'chirp', 'uncertainty.k_stiff': 1.3,
                                'uncertainty.j_eq': 0.8}),
    'dismc_bl': ('dismc', {'lambda': 10.0, 'switching': 'boundary_layer', 'boundary_layer': 1.0,
                           'disturbance.enabled': True}),
    'dismc_st': ('dismc', {'switching': 'super_twisting', 'disturbance.enabled': True}),
    'dismc_sat': ('dismc', {'voltage_limit': 0.2, 'reference.type': 'step', 'reference.amplitude': 1.0}),
    'dcsmc_obs': ('dcsmc', {'preset': 'bench', 'feedback': 'observer'}),
    'ismc_obs_st': ('ismc', {'preset': 'bench', 'feedback': 'observer',
                             'observer.type': 'super_twisting'}),
}
BATCHES = ('ismc_aw', 'ismc_bench_amp', 'csmc_interlock', 'csmc_st_d', 'ismc_p03_square')


def fingerprint(*arrays) -> str:
    digest = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(np.asarray(array, dtype=float))
        digest.update(np.where(array == 0.0, 0.0, array).tobytes())
    return digest.hexdigest()[:16]


@pytest.mark.parametrize('name', SIMULATIONS)
def test_simulate_reproduces_the_recorded_trajectory(name):
    kind, settings = SIMULATIONS[name]
    r = simulate(kind, {'duration': 4.0, **settings})
    check(f'sim/{name}', fingerprint(r.states, r.voltage, r.command, r.reference, r.error, r.sliding,
                                     r.final_state, [r.metrics[k] for k in sorted(r.metrics)]))
    if r.estimates is not None:
        check(f'sim/{name}/est', fingerprint(r.estimates))


@pytest.mark.parametrize('name', BATCHES)
def test_simulate_batch_reproduces_the_recorded_runs(name):
    kind, settings = SIMULATIONS[name]
    b = simulate_batch(kind, draw_factors(5, 0.3, seed=3), {'duration': 3.0, **settings}, record=True)
    check(f'batch/{name}', fingerprint(b.states, b.voltage, b.command, b.error, b.sliding, b.final_state))
    check(f'batch/{name}/metrics', fingerprint(*[b.metrics[k] for k in sorted(b.metrics)]))


@pytest.mark.parametrize('limit', [1000.0, 1.0], ids=['free', 'clamped'])
@pytest.mark.parametrize('switching', ['power', 'boundary_layer', 'super_twisting'])
@pytest.mark.parametrize('kind', ['csmc', 'ismc', 'dcsmc', 'dismc'])
def test_node_path_update_reproduces_the_recorded_outputs(kind, switching, limit):
    """What the controller nodes publish, for a random walk of states with uneven stamps."""
    rng = np.random.default_rng(1)
    states = np.cumsum(rng.normal(scale=[0.01, 0.001, 0.05, 0.2], size=(3000, 4)), axis=0)
    law = make_controller(kind, {'switching': switching, 'voltage_limit': limit, 'lambda': 3.0})
    rows = []
    for k, x in enumerate(states):
        o = law.update(k * 1e-3 + (0.0005 if k % 7 == 0 else 0.0), x)
        rows.append([o.voltage, o.equivalent, o.switching, o.sliding, o.error, o.error_rate,
                     o.error_integral, *o.reference])
    check(f'update/{kind}/{switching}/{limit}', fingerprint(rows))


def test_plant_step_reproduces_the_recorded_rig():
    plant = FlexibleLinkPlant(PlantSettings.from_mapping({'preset': 'bench', 'disturbance.enabled': True}),
                              1e-3)
    rows = []
    for k in range(3000):
        v = plant.step(np.sin(k * 0.01) * 12.0)
        rows.append([v, *plant.state, plant.saturated_samples])
    check('plant/bench', fingerprint(rows))
