"""The options every client command (`wmra joystick`, `say`, `record`, `keypoints`) takes to reach the service."""

from __future__ import annotations


def add_client_options(p) -> None:
    p.add_argument("--connect", metavar="ENDPOINT", help="the service's zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--arm", metavar="NAME", help="arm name (default jaco)")
