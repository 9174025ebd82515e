"""pip, with the environment markers of another platform (``build.py``'s resolve)."""
# pip evaluates environment markers (platform_system == "Linux", python_version < "3.12")
# for the interpreter it runs in, even with --platform/--python-version: evaluate them for
# the target instead, so torch's nvidia-* wheels stay out of Windows/macOS and setuptools
# comes in for Python 3.13.
import json, sys
from pip._vendor.packaging import markers
target = json.loads(sys.argv.pop(1))
default = markers.default_environment
markers.default_environment = lambda: {**default(), **target}
from pip._internal.cli.main import main
sys.exit(main())
