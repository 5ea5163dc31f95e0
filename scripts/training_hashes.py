"""Hashes of short training runs of every method on the test room: the whole final state, the
episode log and the evaluations. A change that must leave training bitwise the same prints the
same lines before and after it on one host (`ldsc_jax.runs.hashes`, which tests/test_claims.py
also runs); the first line names the host (`host_key`: its processor and jax).

    python scripts/training_hashes.py [--methods ldsc,dsc,ddpg,soft_option_critic,option_critic] [--episodes 12]
    python scripts/training_hashes.py --methods ldsc --set physics.unroll=true   # a setting that must not change them
"""

from __future__ import annotations

import argparse

from ldsc_jax.runs.hashes import EPISODES, host_key, training_hash_line


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", default="ldsc,dsc,ddpg,soft_option_critic,option_critic")
    p.add_argument("--episodes", type=int, default=EPISODES)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override on top of the hash runs' own settings")
    args = p.parse_args()
    print(f"# host: {host_key()}", flush=True)
    for method in args.methods.split(","):
        print(training_hash_line(method, args.episodes, overrides=args.set), flush=True)


if __name__ == "__main__":
    main()
