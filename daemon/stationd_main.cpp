// stationd: placeholder until the station loop lands.
int main() { return 0; }
