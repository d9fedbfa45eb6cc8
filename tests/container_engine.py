"""A container engine for the `docker` tests: find one or start a private dockerd, and build
the base image locally (no registry serves base images here).

    engine = Engine.find_or_start(work_dir)   # or pytest.skip(reason) via `skip_reason`
    base = build_base(engine)                 # "swarm-test-base:<hash>", cached as a tarball
    engine.docker("build", ...)
    engine.stop()                             # only if it started the daemon

The base is a minimal Debian (debootstrap, the host's own Debian mirror) with python3 and
pip, plus the project's dependencies and those of the extras the test image is built with
(`BASE_EXTRAS`) installed from the host's pip (its configured index and wheel cache),
since the image build cannot reach a registry of its own. The rootfs
tarball is cached in `BASE_CACHE/<hash>.tar`, the hash taken over everything that goes
into it, so only the first run pays for debootstrap.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

import tomllib

ROOT = Path(__file__).resolve().parents[1]
BASE_CACHE = Path(os.environ.get("SWARM_DOCKER_BASE_CACHE", "/var/cache/swarm-docker-base"))
SUITE = "bookworm"  # the host's and python:3.11-slim's Debian: python 3.11
BASE_PACKAGES = ["python3", "python3-pip", "ca-certificates"]
# The extras the docker test's image is built with (`EXTRAS=[ros2]`, so that one image runs
# both faces): their dependencies go into the base too, as the offline build fetches nothing.
BASE_EXTRAS = ["ros2"]
BASE_RECIPE_VERSION = 2  # bump when build_base changes what it puts into the image


def _run(args: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, **kwargs)


class Engine:
    """The docker CLI pointed at a working daemon; `started` if this process started it."""

    def __init__(
        self, env: dict, daemon: Optional[subprocess.Popen] = None, work: Optional[Path] = None
    ):
        self.env = env
        self.daemon = daemon
        self.work = work

    @property
    def started(self) -> bool:
        return self.daemon is not None

    def docker(self, *args: str, timeout: float = 600, check: bool = True, **kwargs):
        result = _run(["docker", *args], timeout, env=self.env, **kwargs)
        if check and result.returncode != 0:
            raise RuntimeError(
                f"docker {' '.join(args[:3])} failed ({result.returncode}): "
                f"{(result.stderr or result.stdout)[-2000:]}"
            )
        return result

    @staticmethod
    def _answers(env: dict) -> bool:
        try:
            return (
                _run(["docker", "info", "--format", "{{.ServerVersion}}"], 20, env=env).returncode
                == 0
            )
        except (OSError, subprocess.TimeoutExpired):
            return False

    @classmethod
    def find_or_start(cls, work: Path) -> tuple[Optional[Engine], str]:
        """(an engine, "") or (None, why no engine can run here)."""
        if shutil.which("docker") is None:
            return None, "no docker CLI (apt-get install docker.io)"
        env = dict(os.environ)
        if cls._answers(env):
            return cls(env), ""
        dockerd = shutil.which("dockerd")
        if dockerd is None:
            return (
                None,
                "no running docker daemon and no dockerd to start (apt-get install docker.io)",
            )
        if os.geteuid() != 0:
            return None, "no running docker daemon, and starting dockerd needs root"
        # A private daemon: its own socket, state and data, so it meets no other dockerd.
        # overlay2 where the kernel allows it (vfs copies the whole image for every build
        # step: minutes instead of seconds), else vfs.
        errors = []
        for driver in ("overlay2", "vfs"):
            engine, why = cls._start(dockerd, work / driver, driver, env)
            if engine is not None:
                return engine, ""
            errors.append(f"{driver}: {why}")
        return None, "dockerd did not start (" + "; ".join(errors) + ")"

    @classmethod
    def _start(cls, dockerd: str, work: Path, driver: str, env: dict):
        work.mkdir(parents=True, exist_ok=True)
        socket = work / "docker.sock"
        with open(work / "dockerd.log", "w") as log:
            daemon = subprocess.Popen(
                [
                    dockerd,
                    f"--storage-driver={driver}",
                    "--iptables=false",
                    "--ip6tables=false",
                    "--bridge=none",
                    f"--host=unix://{socket}",
                    f"--data-root={work / 'data'}",
                    f"--exec-root={work / 'exec'}",
                    f"--pidfile={work / 'dockerd.pid'}",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        env = {**env, "DOCKER_HOST": f"unix://{socket}"}
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if daemon.poll() is not None:
                break
            if socket.exists() and cls._answers(env):
                return cls(env, daemon, work), ""
            time.sleep(0.5)
        _stop_daemon(daemon)
        lines = (work / "dockerd.log").read_text()[-300:].strip().splitlines()
        return None, lines[-1] if lines else "no output"

    def stop(self) -> None:
        if self.daemon is not None:
            _stop_daemon(self.daemon)
            self.daemon = None


def _stop_daemon(daemon: subprocess.Popen) -> None:
    """SIGTERM to dockerd's group (it and its containerd), then wait until all of it is gone."""
    try:
        os.killpg(daemon.pid, signal.SIGTERM)
        daemon.wait(timeout=30)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(daemon.pid, signal.SIGKILL)
        daemon.wait(timeout=10)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.killpg(daemon.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    try:
        os.killpg(daemon.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def remove_work(work: Path) -> None:
    """The daemon's folder, after it stopped: unmount what it left mounted (a network
    namespace file), then delete."""
    prefix = str(work.resolve()) + "/"
    with open("/proc/self/mounts") as mounts:
        points = [line.split()[1] for line in mounts if line.split()[1].startswith(prefix)]
    for point in sorted(points, key=len, reverse=True):
        subprocess.run(["umount", "-l", point], capture_output=True, timeout=30)
    # containerd runs in a session of its own and may still write its state while it exits.
    deadline = time.monotonic() + 20
    while work.exists() and time.monotonic() < deadline:
        shutil.rmtree(work, ignore_errors=True)
        time.sleep(0.5)


# --- the base image -----------------------------------------------------------------------


def debian_mirror() -> Optional[str]:
    """The host's own Debian mirror, from its apt sources (deb822 or one-line format)."""
    candidates = [Path("/etc/apt/sources.list"), *sorted(Path("/etc/apt/sources.list.d").glob("*"))]
    for path in candidates:
        try:
            text = path.read_text()
        except OSError:
            continue
        if path.suffix == ".sources" or "URIs:" in text:
            for match in re.finditer(r"^URIs:\s*(\S+)", text, flags=re.M):
                if "security" not in match.group(1):
                    return match.group(1)
        for match in re.finditer(r"^deb\s+(?:\[[^\]]*\]\s+)?(\S+)\s+(\S+)", text, flags=re.M):
            if "security" not in match.group(1):
                return match.group(1)
    return None


def project_dependencies() -> list[str]:
    with open(ROOT / "pyproject.toml", "rb") as handle:
        return list(tomllib.load(handle)["project"]["dependencies"])


def extra_dependencies() -> list[str]:
    """The requirements of BASE_EXTRAS (the `ros2` extra: xxhash), from pyproject.toml."""
    with open(ROOT / "pyproject.toml", "rb") as handle:
        extras = tomllib.load(handle)["project"]["optional-dependencies"]
    return [requirement for extra in BASE_EXTRAS for requirement in extras[extra]]


def base_hash() -> str:
    inputs = {
        "recipe": BASE_RECIPE_VERSION,
        "suite": SUITE,
        "packages": BASE_PACKAGES,
        "dependencies": project_dependencies(),
        "extras": extra_dependencies(),  # a base cached without them is built again
        "python": f"{sys.version_info[0]}.{sys.version_info[1]}",
    }
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def base_tarball() -> Path:
    return BASE_CACHE / f"base-{base_hash()}.tar"


def build_base_tarball(log) -> Path:
    """debootstrap + the dependencies, as a rootfs tarball in the cache (if not there yet)."""
    tarball = base_tarball()
    if tarball.exists():
        return tarball
    mirror = debian_mirror()
    if mirror is None:
        raise RuntimeError("no Debian mirror in the host's apt sources for debootstrap")
    BASE_CACHE.mkdir(parents=True, exist_ok=True)
    rootfs = BASE_CACHE / f"rootfs-{base_hash()}"
    shutil.rmtree(rootfs, ignore_errors=True)
    try:
        steps = [
            [
                "debootstrap",
                "--variant=minbase",
                f"--include={','.join(BASE_PACKAGES)}",
                SUITE,
                str(rootfs),
                mirror,
            ],
            # The dependencies, from the host's pip (its index and wheels): same Python minor.
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--quiet",
                "--no-warn-script-location",
                "--target",
                str(rootfs / "usr/local/lib/python3.11/dist-packages"),
                *project_dependencies(),
                *extra_dependencies(),
                "setuptools>=68",
                "wheel",
            ],
        ]
        for step in steps:
            started = time.monotonic()
            result = _run(step, 1800)
            took = time.monotonic() - started
            name = "debootstrap" if step[0] == "debootstrap" else "pip install (dependencies)"
            log(f"{name}: {took:.0f} s (exit {result.returncode})")
            if result.returncode != 0:
                raise RuntimeError(
                    f"{' '.join(step[:3])} failed: {(result.stderr or result.stdout)[-1500:]}"
                )
        for cache in ("var/cache/apt/archives", "var/lib/apt/lists"):
            for item in (rootfs / cache).glob("*"):
                if item.is_file():
                    item.unlink()
        partial = tarball.with_suffix(".partial")
        result = _run(["tar", "-C", str(rootfs), "--numeric-owner", "-cf", str(partial), "."], 600)
        if result.returncode != 0:
            raise RuntimeError(f"tar failed: {result.stderr[-500:]}")
        partial.rename(tarball)  # only a complete tarball counts as cached
        return tarball
    finally:
        shutil.rmtree(rootfs, ignore_errors=True)


def import_base(engine: Engine, tarball: Path) -> str:
    tag = f"swarm-test-base:{base_hash()}"
    engine.docker("import", str(tarball), tag, timeout=900)
    return tag


def base_build_prerequisites() -> str:
    """ "" if a base can be built (or is cached) here, else why not."""
    if base_tarball().exists():
        return ""
    if shutil.which("debootstrap") is None:
        return "debootstrap is not installed (apt-get install debootstrap) and no cached base"
    if os.geteuid() != 0:
        return "building the base needs root (debootstrap) and none is cached"
    return ""


if __name__ == "__main__":
    # `python tests/container_engine.py build-base`: .ci/run builds the docker test's base
    # before the tests when it is not cached (a cold build takes minutes).
    if sys.argv[1:] != ["build-base"]:
        sys.exit("usage: python tests/container_engine.py build-base")
    why = base_build_prerequisites()
    if why:
        print(f"docker test base: not built: {why}", flush=True)
        sys.exit(0)
    if base_tarball().exists():
        print(f"docker test base: cached ({base_tarball()})", flush=True)
        sys.exit(0)
    started = time.monotonic()
    try:
        built = build_base_tarball(lambda text: print(f"docker test base: {text}", flush=True))
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as error:
        sys.exit(f"docker test base: the build failed: {error}")
    print(f"docker test base: built {built} in {time.monotonic() - started:.0f} s", flush=True)
