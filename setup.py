"""The one compiled part of testbed: the KKT factorization Ipopt loads (testbed/optimal/kkt.c).

Everything else is declared in pyproject.toml; setuptools reads both.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("testbed.optimal._kkt", ["testbed/optimal/kkt.c"], extra_compile_args=["-O2"],
                             define_macros=[("TESTBED_PYTHON_MODULE", "1")])])
