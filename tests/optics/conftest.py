"""Optics tests run torch single-threaded.

On small batched FFTs (the grids of these tests are 8 to 512 px) torch's OpenMP path costs a ~15 ms
floor per call with 2 threads against microseconds with one, which made gradcheck (hundreds of calls)
take 12 s per operator on the 2-core CI machine. Results do not depend on the thread count.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def single_threaded_torch() -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
