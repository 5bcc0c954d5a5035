"""Regenerate the sample logs in data/: synthetic drives like the thesis's four trials.

The thesis's field data (Scania 144L530, Sodertalje 1995) is not public, so the
sample logs are synthetic: Model 1 with the transmission sensor filter (3.6),
alpha = 0.10 s, on the default vehicle, driven with repeated accelerator steps
(driveline_id.synthetic), 120 s each, fixed seeds.

    python scripts/make_sample_data.py            # writes data/trial1.csv ... trial4.csv
    python scripts/make_sample_data.py --out DIR  # somewhere else

Each log gets ``<name>.truth.yaml`` (the true parameters, drvid.params/1 form);
trial1 is also written as Parquet. ``j1939_gear1.mf4`` is a drive like trial1 (60 s)
recorded as a truck's CAN logger records it: raw J1939 frames in MDF4;
``drive_j1939.mf4`` a whole drive (idle, launch, gears 2-6 and back to 5, five
shifts with the clutch open) recorded the same way. The same
software gives byte-identical CSV, Parquet and truth files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from driveline_id.synthetic import DriveSpec, synthesize, write_log, write_truth

ROOT = Path(__file__).resolve().parents[1]
MODEL = "model1+transmission_sensor_lag"
ALPHA = 0.10        # s, transmission sensor filter (3.6)
DURATION = 120.0    # s

#: name -> (gear, road slope [%], seed, description), thesis section 3.3
TRIALS = {
    "trial1": (1, 0.0, 1, "gear 1, flat road (thesis trial 1, fig. 3.5)"),
    "trial2": (5, 0.0, 2, "gear 5, flat road (thesis trial 2, fig. 3.6)"),
    "trial3": (5, 16.0, 3, "gear 5, 16 % uphill (thesis trial 3, fig. 3.7)"),
    "trial4": (8, 0.0, 4, "gear 8, flat road (thesis trial 4, fig. 3.8)"),
}
PARQUET = ("trial1",)
#: name -> (gear, seed, duration [s]) of the raw J1939 recordings (MDF4)
RECORDINGS = {"j1939_gear1": (1, 11, 60.0)}
#: name -> (gears, seed, stretch [s]) of whole drives recorded as raw J1939 (MDF4)
DRIVES = {"drive_j1939": ((2, 3, 4, 5, 6, 5), 12, 30.0)}


def make(out_dir: Path, only: list[str] | None = None, verbose: bool = False) -> list[Path]:
    """Write the sample logs (all, or those named in ``only``) to ``out_dir``."""
    out_dir = Path(out_dir)
    written = []
    for name, (gear, slope, seed, what) in TRIALS.items():
        if only is not None and name not in only:
            continue
        spec = DriveSpec(model=MODEL, gear=gear, slope_percent=slope, duration=DURATION,
                         seed=seed, values={"alpha": ALPHA})
        log, truth = synthesize(spec)
        files = [out_dir / f"{name}.csv"]
        if name in PARQUET:
            files.append(out_dir / f"{name}.parquet")
        for f in files:
            write_log(f, log)
        files.append(out_dir / f"{name}.truth.yaml")
        write_truth(files[-1], truth)
        written += files
        if verbose:
            print(f"{name}: {what}, seed {seed}, {len(log)} rows -> "
                  + ", ".join(f.name for f in files))
    from driveline_id.can_recording import record_j1939, record_whole_drive

    recordings = {
        **{name: (lambda g=gear, sd=seed, d=duration: record_j1939(DriveSpec(
            model=MODEL, gear=g, duration=d, seed=sd, values={"alpha": ALPHA})),
            f"gear {gear}, seed {seed}") for name, (gear, seed, duration) in RECORDINGS.items()},
        **{name: (lambda g=gears, sd=seed, st=stretch: record_whole_drive(
            g, seed=sd, stretch=st, model=MODEL, values={"alpha": ALPHA}),
            f"gears {gears}, seed {seed}") for name, (gears, seed, stretch) in DRIVES.items()},
    }
    for name, (record, what) in recordings.items():
        if only is None or name in only:
            written += _write_recording(out_dir, name, record, what if verbose else None)
    return written


def _write_recording(out_dir: Path, name: str, record, what: str | None) -> list[Path]:
    """Simulate and write one raw J1939 recording (MDF4) and its truth file."""
    from driveline_id.can_recording import write_can_mf4

    frames, truth = record()
    files = [out_dir / f"{name}.mf4", out_dir / f"{name}.truth.yaml"]
    write_can_mf4(files[0], frames)
    write_truth(files[1], truth)
    if what is not None:
        print(f"{name}: {what}, {len(frames)} J1939 frames -> "
              + ", ".join(f.name for f in files))
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "data",
                    help="directory to write to (default: data/ of the repository)")
    ap.add_argument("trials", nargs="*", metavar="TRIAL",
                    help=f"trials to write: {', '.join(TRIALS)} (default: all)")
    args = ap.parse_args(argv)
    known = [*TRIALS, *RECORDINGS, *DRIVES]
    unknown = [t for t in args.trials if t not in known]
    if unknown:
        ap.error(f"unknown trial {unknown[0]!r}; known: {', '.join(known)}")
    args.out.mkdir(parents=True, exist_ok=True)
    make(args.out, only=args.trials or None, verbose=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
