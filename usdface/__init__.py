"""usdface: measured faces to layered USD assets.

Importing the package registers usdface's codeless USD schemas with the USD
plugin registry, which must happen before any stage is created or opened.
"""

__version__ = "0.1.0"

from usdface.usd import schema as _schema

_schema.register()
