"""Compiled C, built once per machine and cached: CasADi functions and CILQG's backward pass.

CasADi's virtual machine evaluates the belief dynamics' Jacobian in about 250 µs; the same
function as generated C is 3–4× faster. The C source is generated (or, for the backward pass,
shipped as ``planner/backward_pass.c``), compiled with the system C compiler and loaded
(``casadi.external``, ``ctypes``); the library is cached under ``$SWARMTRACK_CACHE`` (default
``~/.cache/swarmtrack``) by a hash of its source, so it is built once (about 10 s for the
Jacobian). This cache and the shipped C source are the only file access in ``planner``.
Without a C compiler CasADi's interpreter (and for the backward pass NumPy) is used and the
result is the same, only slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

# optimisation flags of the generated C (portable: no -march, the cache may travel in an
# image); SWARMTRACK_CFLAGS replaces them, and the flags are part of the cache key
CFLAGS = ("-O1",)


def cache_dir() -> Path:
    return Path(os.environ.get("SWARMTRACK_CACHE", Path.home() / ".cache" / "swarmtrack"))


def shared_library(name: str, source: bytes, flags: tuple[str, ...] = CFLAGS) -> Path | None:
    """The C ``source`` built as a shared library under :func:`cache_dir` (once: the file name
    holds a hash of the source, the flags and CasADi's version), or ``None`` without a C
    compiler or when the build fails (with a warning). ``SWARMTRACK_CFLAGS`` replaces
    ``flags`` for every library built (for measuring flags; the backward pass's C is written
    for IEEE arithmetic: not ``-ffast-math``)."""
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None or os.environ.get("SWARMTRACK_NO_COMPILE"):
        return None
    chosen = os.environ.get("SWARMTRACK_CFLAGS", " ".join(flags)).split()
    digest = hashlib.sha256(source + str(ca.CasadiMeta.version()).encode()
                            + " ".join(chosen).encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}_{digest}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            c_file = Path(tmp, f"{name}.c")
            c_file.write_bytes(source)
            tmp_so = Path(tmp, target.name)
            result = subprocess.run([cc, *chosen, "-fPIC", "-shared", str(c_file), "-o",
                                     str(tmp_so), "-lm"], capture_output=True, check=False)
            if result.returncode != 0:
                warnings.warn(f"{name}: the C build failed, running interpreted: "
                              f"{result.stderr.decode(errors='replace')[-500:]}", stacklevel=2)
                return None
            # atomic publish, so parallel processes and threads never load a half-written
            # library
            fd, staged = tempfile.mkstemp(dir=target.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as out:
                out.write(tmp_so.read_bytes())
            os.replace(staged, target)
    return target


def generated_library(name: str, functions: list[ca.Function]) -> Path | None:
    """CasADi's generated C of ``functions`` as one cached library ``name`` (each callable by
    its own name), or ``None`` without a C compiler."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions:
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_bytes()
    return shared_library(name, source)


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` as compiled C when a compiler is available, else ``fn`` itself."""
    target = generated_library(fn.name(), [fn])
    return fn if target is None else ca.external(fn.name(), str(target))
