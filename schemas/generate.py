"""Regenerate usdface/resources/schemas/usdFace/{generatedSchema.usda,plugInfo.json} from schema.usda.

Runs usd-core's usdGenSchema (needs Jinja2), then fills in the
``@PLUG_INFO_*@`` placeholders that a codeless schema library leaves empty.
Usage: ``python schemas/generate.py [OUT_DIR]`` (default: the package's plug-in folder).
"""

import json
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
# The generated plug-in is package data, so that an installed usdface finds it.
OUT = HERE.parent / "usdface" / "resources" / "schemas" / "usdFace"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = pathlib.Path(argv[0]) if argv else OUT
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [sys.executable, "-m", "pxr.Usd.usdGenSchema", str(HERE / "schema.usda"), str(out)],
        check=True, stdout=subprocess.DEVNULL,
    )
    info_path = out / "plugInfo.json"
    text = info_path.read_text()
    for key, value in (("@PLUG_INFO_LIBRARY_PATH@", ""), ("@PLUG_INFO_RESOURCE_PATH@", "."),
                       ("@PLUG_INFO_ROOT@", ".")):
        text = text.replace(key, value)
    # usdGenSchema writes a '#' comment header that strict JSON readers reject.
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    info = json.loads(body)
    info_path.write_text(json.dumps(info, indent=4) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
