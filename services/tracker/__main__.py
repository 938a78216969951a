import sys

from services.tracker.main import main

sys.exit(main())
