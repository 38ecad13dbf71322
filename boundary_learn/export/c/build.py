"""Write an export folder (C files + CMake + pkg-config) and build the generated code on demand.

:func:`write_export` — what ``boundary-learn export c`` writes:

* ``P.h``, ``P.c`` — the generated evaluator (:mod:`~boundary_learn.export.c.generator`);
* ``CMakeLists.txt`` — a static library target ``P``; a C/C++ project adds it with two lines::

      add_subdirectory(path/to/export)                 # the folder written by export c
      target_link_libraries(my_controller PRIVATE P)

* ``P.pc.in`` — a pkg-config file, configured and installed by ``cmake --install``
  (``pkg-config --cflags --libs P`` afterwards).

:func:`build_shared` — the compiled back-end's shared library: the generated source compiled with
the system C compiler (``$CC``, else ``cc``, ``gcc``, ``clang``) and cached under
``$XDG_CACHE_HOME/boundary_learn/c/<key>/`` (default ``~/.cache``), where the key hashes the
model file's SHA-256, the generated source's SHA-256, the scalar type, the compiler and its
flags, the machine and
:data:`~boundary_learn.export.c.generator.GENERATOR_VERSION`. A build goes to a temporary folder
next to the cache entry and is renamed into place (atomic: a concurrent or interrupted build never
leaves a half-written library).

Flags: ``-std=c99 -O3 -ffast-math -fPIC`` (+ ``-march=native`` where the compiler takes it);
``BOUNDARY_LEARN_CFLAGS`` replaces them. ``-ffast-math`` lets the compiler vectorise the dot
products and call libm's vector tanh/exp; it reorders sums (differences from numpy at the 1e-16
relative level) and is used for compiling only — the link step runs without it, so the library
does not switch the process to flush-to-zero.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

from boundary_learn.errors import CompilerError, OutputExistsError
from boundary_learn.export.c.generator import GENERATOR_VERSION, GeneratedCode

__all__ = ["build_shared", "cache_root", "default_cflags", "find_compiler", "write_export"]

CFLAGS_ENV = "BOUNDARY_LEARN_CFLAGS"
_BASE_FLAGS = ["-std=c99", "-O3", "-ffast-math", "-fPIC"]
_flag_cache: dict[str, list[str]] = {}


def find_compiler() -> str:
    """Path of the C compiler (``$CC``, else the first of cc, gcc, clang on the PATH).

    Raises :class:`~boundary_learn.errors.CompilerError` (one line) when there is none."""
    cands = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for c in cands:
        exe = shutil.which(shlex.split(c)[0]) if c.strip() else None
        if exe:
            return exe
    raise CompilerError(
        "no C compiler found (looked for " + ("$CC=" + cands[0] if os.environ.get("CC") else
                                              "cc, gcc, clang") +
        " on the PATH): install one (e.g. `apt install gcc`) or use the numpy evaluator "
        "(--evaluator numpy)"
    )


def _compiler_id(cc: str) -> str:
    try:
        r = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return (r.stdout or r.stderr).splitlines()[0] if (r.stdout or r.stderr) else cc
    except (OSError, subprocess.SubprocessError):
        return cc


def default_cflags(cc: str) -> list[str]:
    """Compile flags: ``$BOUNDARY_LEARN_CFLAGS`` if set, else the defaults (module docstring)."""
    env = os.environ.get(CFLAGS_ENV)
    if env is not None:
        return shlex.split(env)
    if cc not in _flag_cache:
        flags = list(_BASE_FLAGS)
        with tempfile.TemporaryDirectory() as d:
            src = Path(d) / "probe.c"
            src.write_text("int probe(void) { return 0; }\n")
            try:
                r = subprocess.run([cc, "-march=native", "-c", str(src), "-o",
                                    str(Path(d) / "probe.o")], capture_output=True, timeout=60)
                if r.returncode == 0:
                    flags.append("-march=native")
            except (OSError, subprocess.SubprocessError):
                pass
        _flag_cache[cc] = flags
    return list(_flag_cache[cc])


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/boundary_learn/c`` (default ``~/.cache/boundary_learn/c``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "boundary_learn" / "c"


def _run(cmd: list[str], what: str) -> None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.SubprocessError) as e:
        raise CompilerError(f"{what} failed to run ({e}): {shlex.join(cmd)}") from None
    if r.returncode != 0:
        lines = [ln for ln in (r.stderr or r.stdout).splitlines() if "error" in ln.lower()]
        first = (lines or (r.stderr or r.stdout).splitlines() or ["(no output)"])[0]
        raise CompilerError(f"{what} failed (exit {r.returncode}): {first.strip()[:300]} — "
                            f"command: {shlex.join(cmd)[:300]}")


def build_shared(gen: GeneratedCode, *, cache_dir: str | Path | None = None,
                 cflags: list[str] | None = None) -> Path:
    """Path of the shared library of ``gen``, compiled now unless the cache already holds it.

    Args:
        gen: generated code (:func:`~boundary_learn.export.c.generator.generate`).
        cache_dir: cache root (default :func:`cache_root`).
        cflags: compile flags (default :func:`default_cflags`).

    Raises:
        CompilerError: no compiler, or compiling / linking failed (one line).
    """
    cc = find_compiler()
    flags = list(cflags) if cflags is not None else default_cflags(cc)
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    key_src = json.dumps({
        "model_sha256": gen.model_sha256, "prefix": gen.prefix, "float": gen.float_type,
        "source_sha256": hashlib.sha256(gen.source.encode()).hexdigest(),
        "generator": GENERATOR_VERSION, "cc": cc, "cc_id": _compiler_id(cc), "cflags": flags,
        "machine": platform.machine(), "system": platform.system(),
    }, sort_keys=True)
    key = hashlib.sha256(key_src.encode()).hexdigest()
    final = root / key
    lib = final / f"lib{gen.prefix}.so"
    if lib.is_file():
        return lib
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key[:16]}-", dir=root))
    try:
        (tmp / f"{gen.prefix}.h").write_text(gen.header)
        src = tmp / f"{gen.prefix}.c"
        src.write_text(gen.source)
        obj = tmp / f"{gen.prefix}.o"
        _run([cc, *flags, "-c", str(src), "-o", str(obj)], f"compiling {src.name}")
        # linked without -ffast-math: the library must not set flush-to-zero for the process
        _run([cc, "-shared", str(obj), "-o", str(tmp / lib.name), "-lm"], f"linking {lib.name}")
        obj.unlink()
        (tmp / "build.json").write_text(key_src + "\n")
        try:
            os.replace(tmp, final)
        except OSError:
            if not lib.is_file():  # not a concurrent build that won the race
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return lib


def _cmake(gen: GeneratedCode) -> str:
    p = gen.prefix
    return f"""# Generated by boundary-learn export c — model sha256 {gen.model_sha256}
# ({gen.kind}, {gen.form}, {gen.float_type}). Add it to a CMake project with two lines:
#   add_subdirectory(path/to/this/folder)
#   target_link_libraries(your_target PRIVATE {p})
cmake_minimum_required(VERSION 3.10)
project({p} C)
if(NOT TARGET {p})
  add_library({p} STATIC {p}.c)
  target_include_directories({p} PUBLIC
    $<BUILD_INTERFACE:${{CMAKE_CURRENT_SOURCE_DIR}}> $<INSTALL_INTERFACE:include>)
  set_target_properties({p} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON
                        POSITION_INDEPENDENT_CODE ON)
  option({p.upper()}_FAST_MATH "compile {p}.c with -O3 -ffast-math (vectorised sums and tanh)" ON)
  if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options({p} PRIVATE -O3 $<$<BOOL:${{{p.upper()}_FAST_MATH}}>:-ffast-math>)
  endif()
  find_library({p.upper()}_LIBM m)
  if({p.upper()}_LIBM)
    target_link_libraries({p} PUBLIC ${{{p.upper()}_LIBM}})
  endif()
  configure_file(${{CMAKE_CURRENT_SOURCE_DIR}}/{p}.pc.in ${{CMAKE_CURRENT_BINARY_DIR}}/{p}.pc @ONLY)
  install(TARGETS {p} ARCHIVE DESTINATION lib)
  install(FILES {p}.h DESTINATION include)
  install(FILES ${{CMAKE_CURRENT_BINARY_DIR}}/{p}.pc DESTINATION lib/pkgconfig)
endif()
"""


def _pc(gen: GeneratedCode) -> str:
    from boundary_learn._version import __version__

    p = gen.prefix
    return f"""# pkg-config file of {p} (configured by `cmake --install`); then:
#   cc main.c $(pkg-config --cflags --libs {p})
prefix=@CMAKE_INSTALL_PREFIX@
libdir=${{prefix}}/lib
includedir=${{prefix}}/include

Name: {p}
Description: boundary_learn generated evaluator ({gen.kind}/{gen.form}, \
model sha256 {gen.model_sha256[:16]}...)
Version: {__version__}
Cflags: -I${{includedir}}
Libs: -L${{libdir}} -l{p} -lm
"""


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_export(gen: GeneratedCode, out: str | Path, *, force: bool = False) -> list[Path]:
    """Write ``P.h``, ``P.c``, ``CMakeLists.txt`` and ``P.pc.in`` into ``out`` (atomically, file
    by file); an existing file is refused unless ``force`` (:class:`OutputExistsError`)."""
    d = Path(out)
    files = {f"{gen.prefix}.h": gen.header, f"{gen.prefix}.c": gen.source,
             "CMakeLists.txt": _cmake(gen), f"{gen.prefix}.pc.in": _pc(gen)}
    if d.exists() and not d.is_dir():
        raise OutputExistsError(f"--out {d} exists and is not a directory")
    clash = [n for n in files if (d / n).exists()]
    if clash and not force:
        raise OutputExistsError(f"{d / clash[0]} already exists; pass --force to replace the "
                                "generated files, or choose another --out")
    d.mkdir(parents=True, exist_ok=True)
    out_paths = []
    for name, text in files.items():
        _atomic_write(d / name, text)
        out_paths.append(d / name)
    return out_paths
