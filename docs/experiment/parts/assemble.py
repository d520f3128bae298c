"""The script that assembled this run's category folders (kept as run; see report.md).

Usage: ``python docs/experiment/parts/assemble.py CATEGORY OUT N_TEST N_TRAIN ABLATION_N WALL_S``.

results.json + report.md of a category run evaluated in parts: the main run's trials.jsonl (objects
before the first part) and each trials_part_*.jsonl, in object order."""
import json
import sys
from pathlib import Path
from types import SimpleNamespace

from exograsp.experiment.evaluate import Trial
from exograsp.experiment.report import write_report
from exograsp.experiment.run import ExperimentConfig, _json, resolve_ik, summarise
from learning.grasp_inference import GraspModel

c, out, n_test, n_train, abl, wall = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6])
model = GraspModel.load(out / "models" / c)
rows = {}
for f in [out / "trials.jsonl", *sorted(out.glob("trials_part_*.jsonl"))]:
    for line in f.read_text().splitlines():
        d = json.loads(line)
        d.pop("category")
        rows.setdefault(d["name"], d)
names = sorted(rows)
n_test = len(names)  # the finished objects (a partial run lists fewer than planned)
trials = {c: [Trial(**rows[n]) for n in names]}
meta = model.metadata
data = {c: SimpleNamespace(objects=[None] * meta["n_training_objects"], demos=[None] * meta["n_demonstrations"],
                           space=model.shape_space)}
cfg = ExperimentConfig(categories=(c,), n_test=n_test, out=str(out), synergies="demos", n_train=n_train, ablation_n=abl)
_, ik_name = resolve_ik("auto")
res = summarise(cfg, data, {c: model}, model.synergy_space, trials, ik_name, meta["synergy_source"], wall)
res["hold_s"] = 10.0
res["evaluated_in_parts"] = True
(out / "results.json").write_text(json.dumps(res, indent=1, default=_json))
write_report(out, res, data, {c: model}, model.synergy_space)
print(c, res["categories"][c]["learned"], res["categories"][c]["mean"])
