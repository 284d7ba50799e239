"""Reading and writing of every file lbl touches: drive logs, bags, maps, configs."""
