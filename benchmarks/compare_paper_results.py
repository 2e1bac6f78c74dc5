"""Compare the cells of two ``recipes/paper.py`` results.json: 0.3's with the experiments grid's (0.4 on), or two of the latter.

    python benchmarks/compare_paper_results.py OLD/results.json NEW/results.json

0.3 keyed cells by strings (``t2/jsma0.9+owr``), 0.4 by structured keys (``jsma/target=owr/theta=0.9/v0-s0``);
this maps one onto the other and compares every summary field but the wall time and the checkpoint's
absolute path (two checkouts put the shipped files in two places). A field that only the newer file has
(a summary field added since) is listed, not counted as a difference. Exit status 1 if any cell differs.
"""

import json
import sys


def new_path(old_key: str) -> str:
    section, name = old_key.split("/", 1)
    if section == "t1":
        return f"table1/policy={name}/v0-s0"
    if section == "continuous":
        return "continuous/v0-s0"
    if section == "sweep":
        if name.startswith("fgsm"):
            return f"fgsm/epsilon={name[4:]}/v0-s0"
        eps, target = name[len("itfgsm"):].split("+")
        return f"itfgsm/epsilon={eps}/target={target}/v0-s0"
    if name.startswith("djsma+"):
        return f"djsma/target={name[6:]}/v0-s0"
    theta, target = name[len("jsma"):].split("+")
    return f"jsma/target={target}/theta={theta}/v0-s0"


def main(old_file: str, new_file: str) -> int:
    old = json.load(open(old_file))["cells"]
    structured = isinstance(old, list)  # 0.4 on: a list of {path, summary}; 0.3: a dict by string key
    old = {c["path"]: c["summary"] for c in old} if structured else old
    new = {c["path"]: c["summary"] for c in json.load(open(new_file))["cells"]}
    skip, differ, added = {"wall_s", "checkpoint"}, 0, set()
    for key, summary in old.items():
        other = new.get(key if structured else new_path(key))
        if other is None:
            print(f"{key}: missing from {new_file}")
            differ += 1
            continue
        added |= set(other) - set(summary)
        fields = [f for f in set(summary) | set(other) if f not in skip and f in summary
                  and json.dumps(summary.get(f), sort_keys=True) != json.dumps(other.get(f), sort_keys=True)]
        if fields:
            differ += 1
            print(f"{key}: differs in {sorted(fields)}")
    print(f"{len(old) - differ} of {len(old)} cells of {old_file} identical in {new_file} "
          f"(every field but wall_s and checkpoint); {len(new)} cells there in all"
          + (f"; fields only the newer has: {sorted(added)}" if added else ""))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
