"""Write the app's OpenAPI schema: ``python -m motionsplice.server.export_openapi [PATH]``.

The checked-in copy is openapi/openapi.json; tests/test_service_openapi.py fails when it drifts.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DEFAULT_PATH = Path(__file__).resolve().parents[3] / "openapi" / "openapi.json"


def openapi_text() -> str:
    from .app import create_app
    from .settings import Settings

    # The schema does not depend on settings; fixed ones keep the export reproducible.
    schema = create_app(Settings(api_key=None, cors_origins=[], id_secret="export")).openapi()
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else DEFAULT_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(openapi_text())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
