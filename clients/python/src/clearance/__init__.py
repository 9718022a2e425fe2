"""``clearance``: the import name of the Python client in the HTTP contract's sketch
(``from clearance import Client``); everything is :mod:`clearance_client`'s."""

from clearance_client import *  # noqa: F401,F403
from clearance_client import __all__, __version__  # noqa: F401
