from wfjax.cli import main

raise SystemExit(main())
