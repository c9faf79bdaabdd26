"""shallowsim: a Lagrangian shallow-water simulator (SPH and the Natural Volume Method).

The Python API (api.py): `load_case`, `run`, `resume`, `RunResult`, `RunSummary`, `read_summary`,
`CaseError`; loaded on
first use, so that importing a submodule stays cheap.
"""

__version__ = "0.1.0"

_API = {"load_case": "api", "run": "api", "resume": "api", "RunResult": "api", "RunSummary": "summary",
        "read_summary": "summary", "CaseError": "errors"}
__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API or name == "api":
        import importlib   # the API loads on first use: `import shallowsim.errors` stays cheap
        module = importlib.import_module(f"{__name__}.{_API.get(name, name)}")
        return module if name == "api" else getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
