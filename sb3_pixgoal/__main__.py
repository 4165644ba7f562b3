from sb3_pixgoal.cli import main

main()
