from kiss_imu.cli import app

app(prog_name="kiss-imu")
