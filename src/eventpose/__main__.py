from eventpose.cli import main

raise SystemExit(main())
