"""Built-in project plugins. Importing this package registers every module in it."""
from depthkit.plugins._autoload import import_submodules

import_submodules(__name__, __path__)
