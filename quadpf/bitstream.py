"""``python -m quadpf.bitstream`` (``make bitstream``): ``hdl.build``'s command line plus
``--prior FILE``, whose noise model the board's lane is built for (the host's driver
checks it through the graph id)."""
import sys
from pathlib import Path

from hdl import build as hb

from .io import InputError, read_prior


def main(argv=None):
    parser = hb.make_parser(prog="python -m quadpf.bitstream")
    parser.add_argument("--prior", type=Path, default=None,
                        help="prior JSON file whose noise model the lane is built for "
                             "(passed to the top as noise=; hdl.top:make_top takes it)")
    args = parser.parse_args(argv)
    options = {}
    if args.prior is not None:
        try:
            options["noise"] = read_prior(args.prior).noise
        except (InputError, OSError) as e:
            print(f"quadpf.bitstream: error: --prior: {e}", file=sys.stderr)
            return 2
    return hb.run(args, options, prog="quadpf.bitstream")


if __name__ == "__main__":
    sys.exit(main())
