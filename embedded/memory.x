/* A generic Cortex-M4F part with 1 MiB of flash and 128 KiB of RAM (an STM32F405-like map);
   change ORIGIN / LENGTH for your chip. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
