"""A pymarl / EPyMARL QMIX or VDN run's agent.th + mixer.th as a team checkpoint every recipe takes.

    tma import-pymarl --agent results/models/qmix__2s3z/2000000/agent.th \
        --mixer results/models/qmix__2s3z/2000000/mixer.th --config results/sacred/1/config.json --out team.safetensors

The front of :func:`torchrl_marl_attack.teams.pymarl.main` (its module: what is read, and what differs from SMAC).
"""

import sys

from torchrl_marl_attack.teams.pymarl import main as _main


def main(argv=None) -> int:
    return _main(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
