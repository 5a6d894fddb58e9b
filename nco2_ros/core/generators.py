"""
Random generators of the search: numpy's, so that a search without the heatmap needs no torch.

The heatmap walk and its training draw with a ``torch.Generator`` (batched
tensors); the search moves, the least-risk search and the exact checks' Monte
Carlo fallback draw with a ``numpy.random.Generator``.  A caller may hand any of
the three forms below to either side; the same input gives the same draws.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Union

import numpy as np

if TYPE_CHECKING:  # torch is imported only where a torch.Generator is used
    import torch

Seed = Union[int, np.random.Generator, 'torch.Generator']
_SEED_BOUND = 2 ** 63 - 1


def numpy_generator(seed: Seed) -> np.random.Generator:
    """
    Return a numpy generator: for an int ``seed`` its own, for a generator derived draws.

    A numpy generator is returned as it is (the caller's stream goes on); a
    ``torch.Generator`` gives one draw that seeds a fresh numpy generator, so a
    seeded torch stream still fixes every draw after it.
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return np.random.default_rng(int(seed))
    import torch  # a torch.Generator's owner has imported torch already
    if isinstance(seed, torch.Generator):
        return np.random.default_rng(int(torch.randint(_SEED_BOUND, (), generator=seed)))
    raise TypeError(f'a seed is an int, a numpy Generator or a torch.Generator, got '
                    f'{type(seed).__name__}')


def torch_generator(seed: Seed) -> torch.Generator:
    """Return a torch generator: seeded by an int, a torch one as it is, from a numpy one."""
    import torch
    if isinstance(seed, torch.Generator):
        return seed
    if isinstance(seed, np.random.Generator):
        return torch.Generator().manual_seed(int(seed.integers(_SEED_BOUND)))
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return torch.Generator().manual_seed(int(seed))
    raise TypeError(f'a seed is an int, a numpy Generator or a torch.Generator, got '
                    f'{type(seed).__name__}')
