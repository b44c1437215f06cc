# the rivermap CLI
