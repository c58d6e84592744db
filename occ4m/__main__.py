from occ4m.cli import main

raise SystemExit(main())
