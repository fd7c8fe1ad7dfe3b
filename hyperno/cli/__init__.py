"""The ``hyperno`` command line: one module per subcommand, registered by :func:`main`'s parser.

Exit status: 0 on success; 1 when a closed-loop simulation blew up; 2 for an error in the input
or the environment, reported in one line; 3 for an internal error (a bug), also one line.
"""

from ._main import build_parser as build_parser
from ._main import main as main
