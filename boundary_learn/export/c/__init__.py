"""Generated C evaluators of exported models (``boundary-learn export c``) and the compiled
back-end of the evaluator protocol built from them (:func:`load_compiled`).

* :mod:`~boundary_learn.export.c.generator` — model → C99 header + source (one generator per
  form, :data:`~boundary_learn.export.c.generator.GENERATORS`);
* :mod:`~boundary_learn.export.c.build` — write an export folder (with CMake / pkg-config files),
  compile a shared library with the system compiler, cached by the model's hash;
* :mod:`~boundary_learn.export.c.compiled` — ctypes evaluators with the numpy evaluators'
  protocol (``value``, ``gradient``, ``evaluate``, ``evaluate_directional``, ``margin``,
  ``check_robot``, ``check_limits``).
"""

from boundary_learn.export.c.generator import (
    FLOAT_TYPES,
    GENERATOR_VERSION,
    GENERATORS,
    CodegenError,
    GeneratedCode,
    generate,
)

__all__ = [
    "FLOAT_TYPES",
    "GENERATORS",
    "GENERATOR_VERSION",
    "CodegenError",
    "GeneratedCode",
    "generate",
]
