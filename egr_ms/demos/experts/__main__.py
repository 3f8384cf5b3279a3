from egr_ms.demos.experts import main

main()
