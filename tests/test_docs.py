"""The examples in the docstrings run (doctest). Examples that need a long compile or a file are
marked ``+SKIP`` in place; everything else executes and must print what it shows."""

import doctest
import importlib
import pkgutil

import jax.numpy as jnp
import numpy as np
import pytest

import jaximp

MODULES = sorted(m.name for m in pkgutil.iter_modules(jaximp.__path__) if not m.name.startswith("_"))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(f"jaximp.{name}")
    globs = {**vars(module), "jaximp": jaximp, "np": np, "jnp": jnp, "load_arm": jaximp.load_arm}
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(module, globs=globs):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} failing examples in jaximp.{name} (see the output above)"
