"""Build hook for the optional C parser of events.txt; the metadata lives in pyproject.toml.

The extension is optional: if it does not compile, installation still succeeds and
:mod:`eventpose.io.text` reads with its pyarrow path.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "eventpose.io._fastparse",
            sources=["src/eventpose/io/_fastparse.c"],
            optional=True,
        )
    ]
)
