"""``python -m quadpf.bitstream`` (``make bitstream``): ``hdl.build``'s command line plus
``--prior FILE``, whose noise model is checked against the datapath's ranges (the noise
model is run-time data: the same bitstream serves every prior within them), and
``--lanes N``."""
import sys
from pathlib import Path

from hdl import build as hb

from .io import InputError, read_prior


def main(argv=None):
    parser = hb.make_parser(prog="python -m quadpf.bitstream")
    parser.add_argument("--prior", type=Path, default=None,
                        help="prior JSON file whose noise model is checked against the "
                             "datapath's ranges (the same bitstream serves every such prior)")
    parser.add_argument("--lanes", type=int, default=None,
                        help="datapath lanes (a power of two; default: the top's own, "
                             "hdl.top.DEFAULT_LANES)")
    args = parser.parse_args(argv)
    if args.lanes is not None and args.lanes not in (1, 2, 4, 8, 16):
        parser.error(f"--lanes must be a power of two, 1 to 16, not {args.lanes}")
    options = {} if args.lanes is None else {"lanes": args.lanes}
    if args.prior is not None:
        try:
            options["noise"] = read_prior(args.prior).noise
        except (InputError, OSError) as e:
            print(f"quadpf.bitstream: error: --prior: {e}", file=sys.stderr)
            return 2
    try:
        return hb.run(args, options, prog="quadpf.bitstream")
    except ValueError as e:  # DatapathInputError: the prior's noise is outside the ranges
        if "noise model" not in str(e):
            raise
        print(f"quadpf.bitstream: error: --prior: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
