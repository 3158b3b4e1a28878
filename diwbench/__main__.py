from diwbench.cli import main

raise SystemExit(main())
