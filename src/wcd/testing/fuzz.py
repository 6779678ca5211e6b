"""Malformed variants of valid messages, for fuzzing the policy server's decoder."""

from __future__ import annotations

import random


def mutate(data: bytes, rng: random.Random, max_edits: int = 4) -> bytes:
    """A malformed variant of `data`: 1 to `max_edits` flipped, dropped, inserted or truncated bytes."""
    b = bytearray(data)
    for _ in range(rng.randint(1, max_edits)):
        op = rng.random()
        if op < 0.4 and b:
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op < 0.6 and b:
            del b[rng.randrange(len(b))]
        elif op < 0.8:
            b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
        else:
            b = b[: rng.randrange(len(b) + 1)]
    return bytes(b)
