/* rig_sim: run the rig firmware under simavr with its UART on a pseudo-terminal.
 *
 *   rig_sim FIRMWARE.elf [--current-mv MV] [--force-mv MV] [--counts-per-volt-s K]
 *
 * Prints the terminal's path as the first line of standard output. The
 * ATmega328P runs at 16 MHz, paced to wall-clock time. Around it, a crude rig:
 * the ADC inputs A0 (current) and A1 (force) hold fixed voltages, and a motor
 * whose speed is K counts/s per volt of H-bridge output (read from the firmware's
 * OCR1A and direction pins) turns the quadrature encoder on PD2/PD3; the linear
 * encoder on PD4/PD5 moves one count per 8 motor counts. Enough to see the
 * firmware count, drive and stop; the physics lives in the Python emulator.
 *
 * Single-threaded: the pty is polled between instructions (no uart_pty thread).
 */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#define F_CPU 16000000UL
#define SUPPLY_MV 12000.0
#define PWM_TOP 799.0
/* ATmega328P data-space addresses */
#define REG_PORTB 0x25
#define REG_PORTD 0x2B
#define REG_OCR1AL 0x88
#define REG_OCR1AH 0x89

static volatile sig_atomic_t stop = 0;
static void on_signal(int s) { (void)s; stop = 1; }

static int master = -1;
static int xon = 1;
static uint8_t out_buf[4096];
static size_t out_len = 0;
static uint8_t in_buf[4096];
static size_t in_len = 0, in_pos = 0;

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  if (out_len < sizeof(out_buf)) out_buf[out_len++] = (uint8_t)value;
}
static void xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xon = 1; }
static void xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xon = 0; }

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void service_pty(avr_irq_t *uart_in) {
  if (out_len) {
    ssize_t w = write(master, out_buf, out_len);
    if (w > 0) {
      memmove(out_buf, out_buf + w, out_len - (size_t)w);
      out_len -= (size_t)w;
    } else if (w < 0 && errno != EAGAIN && errno != EINTR) {
      out_len = 0; /* nobody listening: the bytes fall on the floor */
    }
  }
  if (in_pos == in_len) {
    ssize_t r = read(master, in_buf, sizeof(in_buf));
    in_pos = 0;
    in_len = r > 0 ? (size_t)r : 0;
  }
  /* One byte per call: the UART takes them at its own baud rate and says xoff when full. */
  if (xon && in_pos < in_len) avr_raise_irq(uart_in, in_buf[in_pos++]);
}

static const uint8_t GRAY[4] = {0, 1, 3, 2}; /* A | B << 1, forward */

static void set_quadrature(avr_t *avr, char port, int pin_a, long position) {
  uint8_t s = GRAY[((position % 4) + 4) % 4];
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), pin_a), s & 1);
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), pin_a + 1), (s >> 1) & 1);
}

int main(int argc, char **argv) {
  const char *fw = NULL;
  double current_mv = 2500.0, force_mv = 680.0, k_counts = 100.0;
  for (int k = 1; k < argc; k++) {
    if (!strcmp(argv[k], "--current-mv") && k + 1 < argc) current_mv = atof(argv[++k]);
    else if (!strcmp(argv[k], "--force-mv") && k + 1 < argc) force_mv = atof(argv[++k]);
    else if (!strcmp(argv[k], "--counts-per-volt-s") && k + 1 < argc) k_counts = atof(argv[++k]);
    else if (argv[k][0] != '-' && !fw) fw = argv[k];
    else {
      fprintf(stderr, "rig_sim: usage: rig_sim FIRMWARE.elf [--current-mv MV] [--force-mv MV] [--counts-per-volt-s K]\n");
      return 2;
    }
  }
  if (!fw) {
    fprintf(stderr, "rig_sim: no firmware given\n");
    return 2;
  }
  /* simavr logs to standard output: send that to standard error, keeping the
   * real standard output for the one line that names the terminal. */
  fflush(stdout);
  int path_fd = dup(1);
  dup2(2, 1);
  elf_firmware_t f;
  memset(&f, 0, sizeof(f));
  if (elf_read_firmware(fw, &f) != 0) {
    fprintf(stderr, "rig_sim: cannot read %s\n", fw);
    return 2;
  }
  avr_t *avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) {
    fprintf(stderr, "rig_sim: simavr has no atmega328p core\n");
    return 2;
  }
  avr_init(avr);
  f.frequency = F_CPU;
  avr_load_firmware(avr, &f);
  avr->frequency = F_CPU;
  avr->vcc = avr->avcc = avr->aref = 5000;

  int slave;
  char name[256];
  if (openpty(&master, &slave, name, NULL, NULL) < 0) {
    fprintf(stderr, "rig_sim: cannot open a pty: %s\n", strerror(errno));
    return 1;
  }
  struct termios tio;
  tcgetattr(slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio);
  fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), xon_hook, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), xoff_hook, NULL);

  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0), (uint32_t)current_mv);
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC1), (uint32_t)force_mv);
  set_quadrature(avr, 'D', 2, 0);
  set_quadrature(avr, 'D', 4, 0);

  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  dprintf(path_fd, "%s\n", name);
  close(path_fd);

  const avr_cycle_count_t io_every = 400;      /* 25 us */
  const avr_cycle_count_t pace_every = 16000;  /* 1 ms */
  avr_cycle_count_t next_io = 0, next_pace = pace_every, next_motor = 0;
  double t0 = now_s(), motor = 0.0;
  long motor_counts = 0, linear_counts = 0;
  while (!stop) {
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "rig_sim: the firmware stopped (state %d)\n", state);
      break;
    }
    if (avr->cycle >= next_io) {
      next_io = avr->cycle + io_every;
      service_pty(uart_in);
    }
    if (avr->cycle >= next_motor) {
      /* the crude motor: speed proportional to the bridge's output voltage */
      double dt = 1000.0 / F_CPU;
      next_motor = avr->cycle + 1000;
      uint16_t duty = avr->data[REG_OCR1AL] | (avr->data[REG_OCR1AH] << 8);
      int in1 = (avr->data[REG_PORTD] >> 7) & 1, in2 = avr->data[REG_PORTB] & 1;
      double volts = SUPPLY_MV / 1000.0 * duty / PWM_TOP * (in1 && !in2 ? 1 : (in2 && !in1 ? -1 : 0));
      motor += k_counts * volts * dt;
      long target = (long)(motor >= 0 ? motor : motor - 1);
      if (target != motor_counts) { /* one edge per step: at most 16 k counts/s */
        motor_counts += target > motor_counts ? 1 : -1;
        set_quadrature(avr, 'D', 2, motor_counts);
        long lin = motor_counts / 8;
        if (lin != linear_counts) {
          linear_counts = lin;
          set_quadrature(avr, 'D', 4, linear_counts);
        }
      }
    }
    if (avr->cycle >= next_pace) {
      next_pace += pace_every;
      double ahead = (double)avr->cycle / F_CPU - (now_s() - t0);
      if (ahead > 0.0005) usleep((useconds_t)(ahead * 1e6));
    }
  }
  close(master);
  close(slave);
  return 0;
}
