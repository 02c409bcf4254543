from faithpilot.cli import main

raise SystemExit(main())
