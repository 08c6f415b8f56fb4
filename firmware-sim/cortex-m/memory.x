/* STM32F405 (QEMU netduinoplus2): 1 MiB flash, 128 KiB main SRAM (the 64 KiB CCM is not
   used: it is not DMA-capable and QEMU's model does not need it). The budget checked by
   tools/qemu-firmware.sh is flash <= 512 KiB and data + bss + stack reserve <= 128 KiB. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
