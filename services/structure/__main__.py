import sys

from services.structure.main import main

sys.exit(main())
