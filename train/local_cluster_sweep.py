# A two-node Ray cluster on this machine (loopback), and a sweep that joins it: what a real cluster does.
"""Start a Ray head and a worker on 127.0.0.1, run a sweep with --address, show where trials ran.

    python train/local_cluster_sweep.py SWEEP.yml [--out DIR] [--cpus-per-node 1]

Each node offers ``--cpus-per-node`` CPUs and a trial takes one, so with one CPU per node two
concurrent trials must land on different nodes. The nodes are this script's own child processes
(``ray start --block``) and stop when it ends; other Ray runtimes on the machine are left alone.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_command() -> str:
    found = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    if found is None:
        raise SystemExit("the `ray` command is not installed: pip install 'xgo_gym[sweep]'")
    return found


def wait_for_nodes(address: str, count: int, timeout: float = 60.0) -> None:
    """Until the cluster at ``address`` has ``count`` live nodes (deadline ``timeout``)."""
    code = (
        "import ray, sys; ray.init(address=sys.argv[1], log_to_driver=False, configure_logging=False); "
        "print(sum(n['Alive'] for n in ray.nodes()))"
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = subprocess.run(
            [sys.executable, "-c", code, address], capture_output=True, text=True, timeout=60
        )
        if out.returncode == 0 and out.stdout.strip().isdigit() and int(out.stdout.strip()) >= count:
            return
        time.sleep(0.5)
    raise SystemExit(f"the local cluster at {address} did not reach {count} nodes within {timeout:.0f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", help="the sweep file")
    parser.add_argument("--out", default="sweeps/local_cluster", help="the sweep's output folder")
    parser.add_argument("--cpus-per-node", type=int, default=1)
    parser.add_argument("--trials", type=int, default=None, help="override the file's number of trials")
    args = parser.parse_args(argv)

    ray = ray_command()
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = [
        "--node-ip-address",
        "127.0.0.1",
        "--num-cpus",
        str(args.cpus_per_node),
        "--disable-usage-stats",
        "--block",
    ]
    nodes = [
        subprocess.Popen(
            [ray, "start", "--head", "--port", str(port), "--include-dashboard", "false", *common],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        wait_for_nodes(address, 1)
        nodes.append(
            subprocess.Popen(
                [ray, "start", "--address", address, *common],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        wait_for_nodes(address, 2)
        print(f"local cluster: head and worker at {address}, {args.cpus_per_node} CPU each", flush=True)
        command = [
            sys.executable,
            str(HERE / "sweep.py"),
            args.sweep,
            "--out",
            args.out,
            "--address",
            address,
        ]
        if args.trials:
            command += ["--trials", str(args.trials)]
        status = subprocess.run(command).returncode
    finally:
        for node in reversed(nodes):
            node.terminate()
        for node in nodes:
            try:
                node.wait(timeout=30)
            except subprocess.TimeoutExpired:
                node.kill()
    rows = (
        json.loads((Path(args.out) / "trials.json").read_text())
        if (Path(args.out) / "trials.json").exists()
        else []
    )
    by_node: dict[str, list[str]] = {}
    for row in rows:
        by_node.setdefault(row["node_id"] or "?", []).append(row["trial"])
    for node, trials in by_node.items():
        print(f"node {node[:12]}: trials {', '.join(trials)}")
    print(f"{len(rows)} trials on {len([n for n in by_node if n != '?'])} nodes")
    return status


if __name__ == "__main__":
    sys.exit(main())
