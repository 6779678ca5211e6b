"""How a sweep's driver joins a Ray cluster."""

from __future__ import annotations

import pytest

from wcd.eval.backends import driver_node_ip


@pytest.mark.parametrize(
    ("address", "ip"),
    [
        ("127.0.0.1:6379", "127.0.0.1"),
        ("ray://127.0.0.1:10001", "127.0.0.1"),
        ("localhost:6379", "127.0.0.1"),
        ("[::1]:6379", "127.0.0.1"),
        ("10.0.0.5:6379", None),
        ("head.cluster:6379", None),
        ("auto", None),
    ],
)
def test_a_driver_joins_a_loopback_cluster_on_the_loopback_address(address, ip) -> None:
    assert driver_node_ip(address) == ip
