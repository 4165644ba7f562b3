from sb3_pixgoal.zoo.launcher import main

main()
