"""Python client of the clearance distance-to-collision service.

numpy in, numpy out::

    import numpy as np
    from clearance_client import Client, NotFound

    with Client("http://127.0.0.1:8080", token=None) as c:
        c.create("paper", "examples/paper_environment.json")
        q = np.zeros((1000, 7))
        a = c.query("paper", q, mode="hybrid", threshold=0.2, gradient=True)
        a.distance, a.std, a.lower_bound, a.source, a.gradient   # numpy arrays
        c.upload("paper", q[:4], a.distance[:4])                 # model_version + 1

Errors are :class:`ClearanceError` subclasses with ``status``, ``code`` and ``message``
(see :mod:`clearance_client.errors`). The same names are importable as ``clearance``.
"""

__version__ = "0.1.0"

from . import errors as _errors  # noqa: E402
from .client import MODES, Client, QueryResult  # noqa: E402
from .errors import *  # noqa: E402,F401,F403 (the exception classes of errors.__all__)

# the exception classes once, from errors.__all__ (its response decoder stays internal)
__all__ = [
    "__version__",
    "MODES",
    "Client",
    "QueryResult",
    *(name for name in _errors.__all__ if name != "error_from_response"),
]
