"""``nco2-train`` (Algorithm 2) and ``nco2-plot-training`` (the evaluation curves)."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
import sys
from typing import Sequence

from nco2_ros.cli.args import OBJECTIVES, OneLineParser

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'train.yaml'


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog='nco2-train', description=(
        'Train the N(CO)^2 heatmap model with REINFORCE (Algorithm 2); writes checkpoint.pt, '
        'log.csv, baseline.json and model.pt into --out. Data-parallel when started by '
        'torchrun --nproc-per-node K (gloo on the CPU, NCCL with --device cuda, one GPU per '
        'rank): K x batch_size graphs per step.'))
    parser.add_argument('--config', type=Path, required=True,
                        help=f'YAML training config (the paper\'s setup: {DEFAULT_CONFIG.name})')
    parser.add_argument('--seed', type=int, required=True, help='random seed of the run')
    parser.add_argument('--out', type=Path, required=True, help='output directory')
    parser.add_argument('--objective', choices=OBJECTIVES, help='override the config')
    parser.add_argument('--epochs', type=int, help='override the config')
    parser.add_argument('--steps-per-epoch', type=int, help='override the config')
    parser.add_argument('--resume', action='store_true', help='continue from --out/checkpoint.pt')
    parser.add_argument('--threads', type=int, help='torch intra-op threads (default: torch)')
    parser.add_argument('--device', choices=('cpu', 'cuda'), default='cpu',
                        help='where the model trains (the walk runs on the CPU); default cpu')
    args = parser.parse_args(argv)

    import torch  # heavy imports after the argument checks

    from nco2_ros.heatmap.training import train, TrainConfig

    try:
        config = TrainConfig.from_yaml(args.config, objective=args.objective, epochs=args.epochs,
                                       steps_per_epoch=args.steps_per_epoch)
    except (OSError, ValueError) as error:
        print(f'nco2-train: error: {error}', file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        weights = train(config, args.seed, args.out, resume=args.resume, device=args.device)
    except ValueError as error:
        print(f'nco2-train: error: {error}', file=sys.stderr)
        return 2
    if int(os.environ.get('RANK', '0')) == 0:  # torchrun: one line, not one per rank
        print(f'weights: {weights}')
    return 0


def plot_main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog='nco2-plot-training', description=(
        'Plot best-of-100 reward on the four evaluation datasets per epoch for one or more '
        'training runs (the paper\'s evaluation figure).'))
    parser.add_argument('runs', type=Path, nargs='+', help='training output directories')
    parser.add_argument('--output', '-o', type=Path, required=True, help='PNG file')
    args = parser.parse_args(argv)
    for run in args.runs:
        if not (run / 'log.csv').is_file():
            print(f'nco2-plot-training: error: no log.csv in {run}', file=sys.stderr)
            return 2
    plot_training(args.runs, args.output)
    print(f'plot: {args.output}')
    return 0


def plot_training(runs: Sequence[Path], output: Path) -> Path:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    logs = {}
    for run in runs:
        with (run / 'log.csv').open() as handle:
            logs[run] = list(csv.DictReader(handle))
    names = [c for c in next(iter(logs.values()))[0] if c.startswith('n')]
    figure, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), dpi=110)
    for axis, name in zip(axes, names):
        for run, rows in logs.items():
            label = json.loads((run / 'run.json').read_text())['objective'] \
                if (run / 'run.json').exists() else run.name
            axis.plot([int(r['epoch']) for r in rows], [float(r[name]) for r in rows],
                      label=label)
        baseline = runs[0] / 'baseline.json'
        if baseline.exists():
            axis.axhline(json.loads(baseline.read_text())[name], color='0.4', ls='--',
                         label='baseline heuristic')
        axis.set_title(name.replace('_', ' '))
        axis.set_xlabel('epoch')
        axis.set_ylabel('mean best-of-100 reward')
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output)
    plt.close(figure)
    return output


if __name__ == '__main__':
    sys.exit(main())
